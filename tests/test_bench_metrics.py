"""Metrics with known answers."""

from __future__ import annotations

import math

import numpy as np
import torch

from supnerf_bench.evaluation.metrics import (
    depth_error_sums,
    psnr_foreground,
    rotation_error_deg,
    translation_error_m,
)
from supnerf_bench.models.pose_ops import axis_angle_to_matrix


def test_psnr_known_values_and_identical_render():
    target = torch.full((1, 4, 3), 0.5)
    fg = torch.tensor([[True, True, False, False]])
    pred = target.clone()
    pred[0, :2] += 0.1  # squared error 0.01 on the foreground: PSNR = 20 dB
    pred[0, 2:] = 1.0  # background errors do not count
    assert math.isclose(float(psnr_foreground(pred, target, fg)[0]), 20.0, rel_tol=1e-5)
    assert float(psnr_foreground(target, target, fg)[0]) == 100.0  # floored, not inf
    assert math.isnan(float(psnr_foreground(pred, target, torch.zeros_like(fg))[0]))


def test_rotation_error_of_ten_degrees_about_any_axis():
    rng = np.random.default_rng(0)
    axes = torch.tensor(rng.normal(size=(5, 3)), dtype=torch.float64)
    axes = axes / axes.norm(dim=-1, keepdim=True)
    R0 = axis_angle_to_matrix(torch.tensor(rng.normal(size=(5, 3)), dtype=torch.float64))
    R1 = axis_angle_to_matrix(axes * math.radians(10.0)) @ R0
    np.testing.assert_allclose(rotation_error_deg(R1, R0).numpy(), 10.0, atol=1e-6)


def test_translation_error_and_point_weighted_depth_error():
    assert float(translation_error_m(torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[1.0, 5.0, 7.0]]))[0]) == 5.0
    depth = torch.tensor([[10.0, 11.0, 0.0], [20.0, 0.0, 0.0]])
    lidar = torch.tensor([[10.5, 10.0, 3.0], [21.0, 0.0, 0.0]])
    valid = torch.tensor([[True, True, False], [True, False, False]])
    s, n = depth_error_sums(depth, lidar, valid)
    assert s.tolist() == [1.5, 1.0] and n.tolist() == [2, 1]
    # Point-weighted over both objects: 2.5 / 3, not the mean of the per-object means (0.875).
    assert math.isclose(float(s.sum() / n.sum()), 2.5 / 3, rel_tol=1e-6)
