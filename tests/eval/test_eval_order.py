"""Sorting-order strategies (seed 001 section 2.4) on hand-built cases, eqs. 1-3 computed by hand."""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.eval import order

from parceldata import camera
from parceldata.errors import ConfigError

# Three parcels: occlusion degree, sorting-plane normal (world, z up), sorting-point height (m).
OD = np.array([1.0, 0.6, 0.9])
NORMALS = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.28, 0.96]])
HEIGHTS = np.array([1.00, 1.20, 0.75])


def test_vsmf_scores_match_equations_by_hand():
    # Eq. 1: S_NV = (nx^2 + ny^2) / |N|  ->  0, 0.36, 0.0784
    # Eq. 2: S_H = (h - 0.68) / (1.23 - 0.68)  ->  0.32/0.55, 0.52/0.55, 0.07/0.55
    # Eq. 3 with k = (2, 1, 1): S = (2 S_OD + S_NV + S_H) / 4
    s_a = (2 * 1.0 + 0.0 + 0.32 / 0.55) / 4  # 0.64545
    s_b = (2 * 0.6 + 0.36 + 0.52 / 0.55) / 4  # 0.62636
    s_c = (2 * 0.9 + 0.0784 + 0.07 / 0.55) / 4  # 0.50142
    cfg = order.VsmfConfig()
    assert (cfg.k_od, cfg.k_nv, cfg.k_h, cfg.h_min, cfg.h_max) == (2, 1, 1, 0.68, 1.23)  # the paper's values
    np.testing.assert_allclose(order.vsmf_scores(OD, NORMALS, HEIGHTS, cfg), [s_a, s_b, s_c], rtol=1e-12)
    assert order.vsmf_order(OD, NORMALS, HEIGHTS, cfg).tolist() == [0, 1, 2]
    # Equal weights change the order: B's height and incline now outweigh A's visibility.
    eq = order.VsmfConfig(k_od=1, k_nv=1, k_h=1)
    s_eq = [(1.0 + 0.0 + 0.32 / 0.55) / 3, (0.6 + 0.36 + 0.52 / 0.55) / 3, (0.9 + 0.0784 + 0.07 / 0.55) / 3]
    np.testing.assert_allclose(order.vsmf_scores(OD, NORMALS, HEIGHTS, eq), s_eq, rtol=1e-12)
    assert order.vsmf_order(OD, NORMALS, HEIGHTS, eq).tolist() == [1, 0, 2]


def test_s_nv_forms():
    n = np.array([[0.6, 0.0, 0.8], [0.0, 0.0, -2.0]])
    np.testing.assert_allclose(order.s_nv(n, "eq1"), [0.36, 0.0])
    np.testing.assert_allclose(order.s_nv(n, "sine"), [0.6, 0.0])


def test_rsdnn_and_vsmt_orders():
    pos = np.array([[0.5, 0.0, 0.0], [0.1, 0.1, 0.0], [0.3, 0.0, 0.1]])
    assert order.rsdnn_order(pos, np.zeros(3)).tolist() == [1, 2, 0]
    assert order.rsdnn_order(pos, np.array([0.5, 0.0, 0.0])).tolist() == [0, 2, 1]
    assert order.vsmt_order(np.array([0.7, 0.95, 0.7, 0.2])).tolist() == [1, 0, 2, 3]  # ties keep input order


def test_config_is_checked():
    with pytest.raises(ConfigError, match="h_max"):
        order.VsmfConfig(h_min=1.0, h_max=0.5)
    with pytest.raises(ConfigError, match="weights"):
        order.VsmfConfig(k_od=-1)
    with pytest.raises(ConfigError, match="nv_form"):
        order.VsmfConfig(nv_form="cos")


def test_to_up_frame_from_a_downward_camera():
    T = camera.look_at(np.array([0.0, 0.0, 1.5]), np.zeros(3))  # straight down from 1.5 m
    n_w, h = order.to_up_frame(np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 0.0, 0.5]]), T)
    np.testing.assert_allclose(n_w, [[0.0, 0.0, 1.0]], atol=1e-12)  # facing the camera = facing up
    assert h[0] == pytest.approx(1.0)
