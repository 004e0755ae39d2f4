"""The model zoo's registry: each method's protocols, default checkpoint and card, built in or from a plugin.

A method is a :class:`MethodSpec`. The built-in ones (AutoRF, AutoRF+FCOS3D, SUP-NeRF) run with the
toolkit protocol (checkpoints of ``supbench train``) or the release protocol (the authors'
checkpoints), whichever recognises the checkpoint file. A package outside this repository adds a
method by declaring an entry point in the group :data:`~supnerf_bench.models.registry.ENTRY_POINT_GROUP`
(``supnerf_bench.methods``) whose object is a :class:`MethodSpec` or a callable returning one, as
nerfstudio's method configs do; ``supbench run --method <name>`` and ``supbench report`` then treat it
as any other (docs/adding-a-method.md). Nothing here names a plugin.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

from supnerf_bench.fileio import CheckpointFile
from supnerf_bench.models.registry import CARD_DIR, METHODS, network_of, plugin_entry_points
from supnerf_bench.protocols.base import Protocol
from supnerf_bench.protocols.release import ReleaseProtocol
from supnerf_bench.protocols.toolkit import ToolkitProtocol


@dataclass(frozen=True)
class MethodSpec:
    """One method of the zoo.

    ``protocols``: the protocols that run its checkpoints, asked in order which one
    :meth:`~supnerf_bench.protocols.base.Protocol.recognises` a file; ``default_checkpoint``: used when
    ``--checkpoint`` is not given (None: required); ``card``: the model card the report shows (name,
    paper, what it is), merged into ``run.json``'s ``model``.
    """

    name: str
    description: str
    protocols: tuple[Protocol, ...]
    default_checkpoint: Path | None = None
    card: dict = field(default_factory=dict)

    def protocol_for(self, checkpoint: CheckpointFile) -> Protocol:
        """The protocol that runs ``checkpoint`` (a ``ValueError`` naming the file when none does)."""
        for protocol in self.protocols:
            if protocol.recognises(checkpoint):
                return protocol
        names = ", ".join(p.name for p in self.protocols)
        raise ValueError(f"{checkpoint.path}: not a checkpoint of {self.name} (no protocol of it, {names}, reads it)")


# The two protocols of the built-in methods, release first: its test is the file's own layout.
_BUILTIN_PROTOCOLS = (ReleaseProtocol(), ToolkitProtocol())


# The authors' release has checkpoints of SUP-NeRF and AutoRF (autorfmix) only: the paper's ablation
# networks (CodeNeRF, PNet and the methods started from PNet) are the toolkit's.
_TOOLKIT_ONLY = ("codenerf", "pnet", "autorf-pnet", "codenerf-pnet")


def _builtin(name: str) -> MethodSpec:
    # AutoRF+FCOS3D is AutoRF's network started from detections: it has AutoRF's demo checkpoint (and so on).
    checkpoint = CARD_DIR / f"{network_of(name)}-demo.pt"
    protocols = _BUILTIN_PROTOCOLS[1:] if name in _TOOLKIT_ONLY else _BUILTIN_PROTOCOLS
    return MethodSpec(name, METHODS[name], protocols, checkpoint)


@cache
def get_method(name: str) -> MethodSpec:
    """The method ``name``: built in, or loaded from its plugin's entry point (a clear error for neither)."""
    if name in METHODS:
        return _builtin(name)
    eps = plugin_entry_points()
    if name not in eps:
        raise ValueError(f"--method {name!r}: not a method of this installation (methods: {', '.join(all_names())})")
    try:
        obj = eps[name].load()  # type: ignore[attr-defined]
        spec = obj if isinstance(obj, MethodSpec) else obj()
    except Exception as exc:  # a broken plugin must name itself, not crash the command
        raise ValueError(f"--method {name}: its plugin ({eps[name].value}) failed to load: {exc}") from exc  # type: ignore[attr-defined]
    if not isinstance(spec, MethodSpec) or spec.name != name:
        raise ValueError(f"--method {name}: its entry point gives no MethodSpec named {name!r}")
    return spec


def all_names() -> list[str]:
    """Built-in and plugin method names."""
    from supnerf_bench.models.registry import method_names

    return method_names()


def protocol_named(name: str, method: str | None = None) -> Protocol:
    """The protocol called ``name`` (a run folder records it): a built-in one, or ``method``'s own."""
    for protocol in _BUILTIN_PROTOCOLS + (get_method(method).protocols if method else ()):
        if protocol.name == name:
            return protocol
    raise ValueError(f"protocol {name!r}: not a protocol of this installation{f' or of {method}' if method else ''}")
