"""Reading the authors' release checkpoints: key mapping, embeddings, and every kind of bad file."""

from __future__ import annotations

import collections
import os

import pytest
import torch

from supnerf_bench.models.release import (
    ReleaseCheckpointError,
    build_release_model,
    detect_arch,
    is_release_checkpoint,
    load_release_checkpoint,
)
from tests.release_support import key_table, release_checkpoint

ARCHS = ("supnerf", "autorfmix")


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(2)


@pytest.mark.parametrize("arch", ARCHS)
def test_every_release_key_is_mapped(arch):
    """Each ``model_params`` key of the release's table is a parameter or buffer of our network with
    the same shape and dtype, and the network has nothing else."""
    table = key_table(arch)
    ours = build_release_model(arch).state_dict()
    unused = [k for k, _, _ in table if k not in ours]
    missing = [k for k in ours if k not in {k for k, _, _ in table}]
    assert not unused and not missing, f"release keys not mapped: {unused}; our keys not in the release: {missing}"
    wrong = [
        (k, s, tuple(ours[k].shape), d, str(ours[k].dtype))
        for k, s, d in table
        if tuple(ours[k].shape) != s or str(ours[k].dtype) != f"torch.{d}"
    ]
    assert not wrong, f"shape / dtype mismatches: {wrong}"
    assert [k for k, _, _ in table] == list(ours), "registration order differs from the release's"
    assert len(table) == {"supnerf": 350, "autorfmix": 290}[arch]


@pytest.mark.parametrize("arch", ARCHS)
def test_loads_release_file_strictly_with_embeddings(arch):
    path = release_checkpoint(arch)
    raw = torch.load(path, map_location="cpu", weights_only=True)  # no allow-list needed
    assert is_release_checkpoint(raw) and detect_arch(raw["model_params"]) == arch
    ck = load_release_checkpoint(path)  # arch detected
    assert ck.arch == arch and ck.path == path and not ck.cast_keys
    state = ck.model.state_dict()
    for k, v in raw["model_params"].items():
        assert torch.equal(state[k], v), k
    w = raw["shape_code_params"]["weight"]
    rows = raw["optimized_idx"] > 0
    assert rows.sum() == 6  # make_state_dict marks rows 2 and 6 as untrained
    assert torch.equal(ck.mean_shape, w[rows].mean(0, keepdim=True))
    assert torch.equal(ck.mean_texture, raw["texture_code_params"]["weight"][rows].mean(0, keepdim=True))
    assert ck.instoken2idx == raw["instoken2idx"] and ck.niter == raw["niter"] and ck.nepoch == 39
    n_params = sum(p.numel() for p in ck.model.parameters())
    assert n_params == {"supnerf": 49_026_650, "autorfmix": 35_376_452}[arch]


def test_mean_codes_use_all_rows_without_optimized_idx(tmp_path):
    raw = torch.load(release_checkpoint("autorfmix"), map_location="cpu", weights_only=True)
    del raw["optimized_idx"]
    path = tmp_path / "no_idx.pth"
    torch.save(raw, path)
    ck = load_release_checkpoint(path, arch="autorfmix")
    assert ck.optimized_idx is None
    assert torch.equal(ck.mean_shape, raw["shape_code_params"]["weight"].mean(0, keepdim=True))


def _error(path, **kw) -> str:
    with pytest.raises(ReleaseCheckpointError) as exc:
        load_release_checkpoint(path, **kw)
    assert isinstance(exc.value, ValueError)
    assert str(path) in str(exc.value), f"message does not name the file: {exc.value}"
    return str(exc.value)


def test_other_architecture_is_rejected_naming_a_key():
    msg = _error(release_checkpoint("supnerf"), arch="autorfmix")
    assert "supnerf checkpoint, not autorfmix" in msg and "img_encoder.layer4_pose" in msg
    msg = _error(release_checkpoint("autorfmix"), arch="supnerf")
    assert "autorfmix checkpoint, not supnerf" in msg and "layer4_pose" in msg


def test_truncated_random_and_empty_files(tmp_path):
    data = release_checkpoint("autorfmix").read_bytes()
    trunc = tmp_path / "truncated.pth"
    trunc.write_bytes(data[: len(data) // 3])
    # One safe loader (supnerf_bench.fileio.safe_torch_load) words these for every checkpoint.
    assert "truncated, corrupt or not a PyTorch checkpoint" in _error(trunc)
    rnd = tmp_path / "random.pth"
    rnd.write_bytes(os.urandom(4096))
    assert "truncated, corrupt or not a PyTorch checkpoint" in _error(rnd)
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    assert "is empty (0 bytes)" in _error(empty)
    assert "not found" in _error(tmp_path / "absent.pth")


def test_unknown_dicts(tmp_path):
    other = tmp_path / "other.pth"
    torch.save({"state_dict": {"w": torch.zeros(2)}, "epoch": 3}, other)
    msg = _error(other)
    assert "not a release checkpoint" in msg and "'model_params'" in msg
    ours = tmp_path / "toolkit.pth"
    torch.save({"method": "supnerf", "config_sections": {}, "model": {"w": torch.zeros(1)}, "num_instances": 1}, ours)
    assert not is_release_checkpoint(torch.load(ours, weights_only=True))
    assert "supnerf-bench checkpoint" in _error(ours)
    tensor = tmp_path / "tensor.pth"
    torch.save(torch.zeros(3), tensor)
    assert "not a checkpoint dict" in _error(tensor)


def test_bad_model_params_name_the_first_offending_key(tmp_path):
    raw = torch.load(release_checkpoint("autorfmix"), map_location="cpu", weights_only=True)
    params = raw["model_params"]

    def variant(name, new_params):
        d = dict(raw)
        d["model_params"] = new_params
        p = tmp_path / f"{name}.pth"
        torch.save(d, p)
        return p

    missing = collections.OrderedDict((k, v) for k, v in params.items() if k != "rgb.2.bias")
    assert "missing key 'rgb.2.bias'" in _error(variant("missing", missing))
    extra = collections.OrderedDict(params)
    extra["decoder.extra.weight"] = torch.zeros(1)
    assert "unexpected key 'decoder.extra.weight'" in _error(variant("extra", extra))
    shape = collections.OrderedDict(params)
    shape["sigma.0.weight"] = torch.zeros(2, 256)
    msg = _error(variant("shape", shape))
    assert "'sigma.0.weight'" in msg and "(2, 256)" in msg and "(1, 256)" in msg
    codes = dict(raw)
    codes["texture_code_params"] = {"weight": torch.zeros(8, 128)}
    p = tmp_path / "codes.pth"
    torch.save(codes, p)
    assert "texture_code_params" in _error(p)


class _WritesAFile:
    """A pickle payload that would create a file when unpickled."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (exec, (f"open({self.target!r}, 'w').write('pwned')",))


def test_code_running_pickle_is_refused_and_not_run(tmp_path):
    marker = tmp_path / "marker.txt"
    evil = tmp_path / "evil.pth"
    raw = {"model_params": {"x": _WritesAFile(str(marker))}, "shape_code_params": {}, "texture_code_params": {}}
    torch.save(raw, evil)
    assert not marker.exists()
    msg = _error(evil)
    assert not marker.exists(), "loading ran code from the file"
    assert "refused" in msg and "arbitrary code" in msg and "trust=True" in msg


def test_trust_loads_a_genuine_file():
    ck = load_release_checkpoint(release_checkpoint("autorfmix"), arch="autorfmix", trust=True)
    assert ck.arch == "autorfmix"
