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
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'scipy', 'matplotlib')))\n"
        "print(len(create_splits_scenes(verbose=False)['val']), NuScenes.__name__)\n"
        "import sklearn.metrics, matplotlib.pyplot as plt\n"  # the real modules, not placeholders
        "print(type(sys.modules['sklearn.metrics']).__name__, callable(sklearn.metrics.roc_auc_score), plt.__name__)\n"
        "import nuscenes.nuscenes as devkit\n"
        "print(devkit.sklearn.metrics.roc_auc_score is sklearn.metrics.roc_auc_score)\n"
        # the names the devkit took from matplotlib at import resolve on use: rcParams is the real one
        "import matplotlib, matplotlib.axes\n"
        "print(devkit.rcParams['font.family'] == matplotlib.rcParams['font.family'], repr(devkit.Axes))\n"
        "print(devkit.plt.figure is plt.figure)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[:7] == [
        "[]",
        "150 NuScenes",
        "module True matplotlib.pyplot",
        "True",
        "True <deferred matplotlib.axes.Axes>",
        "True",
        "",
    ], out


def test_a_devkit_that_needs_a_deferred_module_at_import_is_imported_without_the_deferral():
    # Without the placeholder for matplotlib.backends.backend_agg, the devkit's `from
    # matplotlib.backends.backend_agg import ...` fails against the placeholder of its parent package:
    # import_devkit then imports the devkit again, for real (slower, but a working devkit).
    code = (
        "import sys\n"
        "import supnerf_bench.datasets.nuscenes as ns\n"
        "ns.DEVKIT_DEFERRED = tuple(m for m in ns.DEVKIT_DEFERRED if m != 'matplotlib.backends.backend_agg')\n"
        "ns.import_devkit()\n"
        "from nuscenes.nuscenes import NuScenes\n"
        "import nuscenes.utils.data_classes as dc\n"
        "print(NuScenes.__name__, type(sys.modules['matplotlib']).__name__, dc.Axes.__module__)\n"
        "print(sorted(m for m in sys.modules if type(sys.modules[m]).__name__ == '_DeferredModule'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[:2] == ["NuScenes module matplotlib.axes._axes", "[]"], out
