"""The model zoo's ResNet blocks are torchvision's: same parameter names, same seeded weights, same outputs."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torchvision.models import resnet as tv

from supnerf_bench.models import resnet


@pytest.mark.parametrize(
    ("ours", "theirs", "inplanes", "planes", "stride"),
    [
        (resnet.BasicBlock, tv.BasicBlock, 16, 16, 1),
        (resnet.BasicBlock, tv.BasicBlock, 8, 16, 2),
        (resnet.Bottleneck, tv.Bottleneck, 32, 8, 1),
        (resnet.Bottleneck, tv.Bottleneck, 16, 8, 2),
    ],
)
def test_block_matches_torchvision(ours, theirs, inplanes, planes, stride):
    def downsample() -> nn.Module | None:
        out = planes * ours.expansion
        if stride == 1 and inplanes == out:
            return None
        return nn.Sequential(nn.Conv2d(inplanes, out, 1, stride, bias=False), nn.BatchNorm2d(out))

    torch.manual_seed(3)
    a = ours(inplanes, planes, stride, downsample())
    torch.manual_seed(3)
    b = theirs(inplanes, planes, stride, downsample())
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb)
    # The same construction order draws the same initial weights from the same seed.
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    with torch.no_grad():  # BatchNorm statistics that are not the identity, so the check has teeth
        for m, n in zip(a.modules(), b.modules()):
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                n.load_state_dict(m.state_dict())
    a.eval(), b.eval()
    x = torch.randn(2, inplanes, 12, 12)
    ya, yb = a(x), b(x)
    assert ya.shape == (2, planes * ours.expansion, 12 // stride, 12 // stride)
    assert torch.equal(ya, yb)


def test_norm_layer_is_used_for_every_normalisation():
    block = resnet.BasicBlock(8, 8, norm_layer=lambda c: nn.GroupNorm(2, c))
    assert [type(m).__name__ for m in block.modules() if "Norm" in type(m).__name__] == ["GroupNorm", "GroupNorm"]
