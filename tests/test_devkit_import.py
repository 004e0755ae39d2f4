"""The nuScenes devkit imported without the explorer's sklearn and pyplot (seconds per command)."""

from __future__ import annotations

import subprocess
import sys


def test_the_devkit_loads_without_its_explorer_dependencies_and_they_still_import_later():
    code = (
        "import sys\n"
        "from supnerf_bench.datasets.nuscenes import DEVKIT_DEFERRED, import_devkit\n"
        "import_devkit()\n"
        "from nuscenes.nuscenes import NuScenes\n"
        "from nuscenes.utils.splits import create_splits_scenes\n"
        "print(sorted(m for m in ('sklearn', 'sklearn.metrics', 'scipy.stats', 'matplotlib.pyplot')"
        " if m in sys.modules))\n"
        "print(len(create_splits_scenes(verbose=False)['val']), NuScenes.__name__)\n"
        "import sklearn.metrics, matplotlib.pyplot as plt\n"  # the real modules, not placeholders
        "print(type(sys.modules['sklearn.metrics']).__name__, callable(sklearn.metrics.roc_auc_score), plt.__name__)\n"
        "import nuscenes.nuscenes as devkit\n"
        "print(devkit.sklearn.metrics.roc_auc_score is sklearn.metrics.roc_auc_score)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[:4] == ["[]", "150 NuScenes", "module True matplotlib.pyplot", "True"], out
