"""The action model of envs.core.constraints (SPEC 4): no action can violate a constraint."""
from __future__ import annotations

import numpy as np
import pytest

from envs.core.constraints import ActionModel

SEEDS = [0, 1, 2]
V_MAX, W_MAX = 1.7, 0.6
# uniform m, mixed m, and the planar unicycle (m = 2 for every body)
MODELS = [
    ("m0", [0, 0, 0], False),
    ("m1", [1, 1, 1, 1], False),
    ("m2", [2, 2], False),
    ("mixed", [0, 1, 2, 1, 0, 2], False),
    ("planar", [2, 2, 2], True),
]


def build(m, planar):
    return ActionModel.build(np.array(m), planar, V_MAX, W_MAX)


def padded_actions(rng, model, lead=(), lo=-1.0, hi=1.0):
    """Random actions in [lo, hi] in each body's first sizes[i] slots, zeros in the padding."""
    a = rng.uniform(lo, hi, lead + (model.n, 6))
    a[..., np.arange(6)[None, :] >= model.sizes[:, None]] = 0.0
    return a


@pytest.mark.parametrize("name, m, planar", MODELS)
def test_sizes_and_layout(name, m, planar):
    model = build(m, planar)
    m = np.array(m)
    expected = np.full(len(m), 2) if planar else 6 - m
    np.testing.assert_array_equal(model.sizes, expected)
    assert model.n == len(m)
    for i, mi in enumerate(m):
        Q = model.allowed[i][:, : 3 - mi]
        q = model.forbidden[i][:, :mi]
        # orthonormal allowed and forbidden bases that together span R^3
        np.testing.assert_array_equal(Q.T @ Q, np.eye(3 - mi))
        np.testing.assert_array_equal(q.T @ q, np.eye(mi))
        np.testing.assert_array_equal(q.T @ Q, np.zeros((mi, 3 - mi)))
        # the padding is zero
        np.testing.assert_array_equal(model.allowed[i][:, 3 - mi:], 0.0)
        np.testing.assert_array_equal(model.forbidden[i][:, mi:], 0.0)
        # SPEC 4 defaults: m = 1 forbids body y, m = 2 forbids body y and z
        forbidden_axes = {0: set(), 1: {1}, 2: {1, 2}}[int(mi)]
        assert {int(np.argmax(np.abs(c))) for c in q.T} == forbidden_axes
        # unpad gives exactly the body's slots
        a = np.arange(model.n * 6, dtype=float).reshape(model.n, 6)
        np.testing.assert_array_equal(model.unpad(a, i), a[i, : model.sizes[i]])
    for arr in (model.basis, model.allowed, model.forbidden, model.projector, model.sizes):
        assert not arr.flags.writeable


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name, m, planar", MODELS)
def test_decode_never_violates_constraints(seed, name, m, planar):
    """q^T v = 0 exactly for every decoded action, including out-of-range values and garbage in
    the padding slots (they are clipped / ignored); planar twists are (v_x, 0, 0, 0, 0, w_z)."""
    rng = np.random.default_rng(seed)
    model = build(m, planar)
    a = rng.uniform(-5, 5, (50, model.n, 6))  # garbage everywhere, padding included
    tw = model.decode(a)
    assert tw.shape == (50, model.n, 6)
    v, w = tw[..., :3], tw[..., 3:]
    viol = np.einsum("nkl,bnk->bnl", model.forbidden, v)
    assert np.abs(viol).max() == 0.0
    # speeds respect the limits
    assert np.abs(v).max() <= V_MAX and np.abs(w).max() <= W_MAX
    if planar:
        np.testing.assert_array_equal(v[..., 1:], 0.0)
        np.testing.assert_array_equal(w[..., :2], 0.0)
    # padding is ignored: decoding with the padding zeroed gives the same twist
    clean = a.copy()
    clean[..., np.arange(6)[None, :] >= model.sizes[:, None]] = 0.0
    np.testing.assert_array_equal(model.decode(clean), tw)
    # v lies in the allowed subspace: P v = v
    np.testing.assert_allclose(np.einsum("nij,bnj->bni", model.projector, v), v, atol=1e-15)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name, m, planar", MODELS)
def test_encode_inverts_decode(seed, name, m, planar):
    rng = np.random.default_rng(seed)
    model = build(m, planar)
    a = padded_actions(rng, model, (40,))
    # include the corners of the box
    a[0] = padded_actions(rng, model, lo=1.0, hi=1.0)
    a[1] = -a[0]
    np.testing.assert_allclose(model.encode(model.decode(a)), a, rtol=0, atol=1e-15)
    # unbatched (n, 6) too
    np.testing.assert_allclose(model.encode(model.decode(a[2])), a[2], rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name, m, planar", MODELS)
def test_encode_projects_and_saturates_preserving_direction(seed, name, m, planar):
    """encode(t) decodes to the allowed part of t (P v, and w_z only when planar), shrunk by one
    factor per part when it exceeds the box: the direction is kept and the largest action is 1."""
    rng = np.random.default_rng(seed)
    model = build(m, planar)
    scale = rng.choice([0.1, 1.0, 10.0], size=(60, 1, 1))
    tw = rng.normal(size=(60, model.n, 6)) * scale
    act = model.encode(tw)
    assert np.abs(act).max() <= 1.0 + 1e-15
    np.testing.assert_array_equal(act[..., np.arange(6)[None, :] >= model.sizes[:, None]], 0.0)
    back = model.decode(act)
    v_allowed = np.einsum("nij,bnj->bni", model.projector, tw[..., :3])
    w_allowed = tw[..., 3:].copy()
    if planar:
        w_allowed[..., :2] = 0.0
    for got, want, vmax in ((back[..., :3], v_allowed, V_MAX), (back[..., 3:], w_allowed, W_MAX)):
        # parallel, same sense, scaled by s in (0, 1]
        norm_w = np.linalg.norm(want, axis=-1)
        cross = np.linalg.norm(np.cross(got, want), axis=-1)
        assert np.all(cross <= 1e-12 * (1 + norm_w**2))
        s = np.einsum("...k,...k->...", got, want) / np.maximum(norm_w**2, 1e-300)
        live = norm_w > 1e-12
        assert np.all((s[live] > 0) & (s[live] <= 1 + 1e-12))
        # unsaturated parts come back exactly; saturated ones have a coefficient at +-1
        coef_peak = np.abs(want).max(axis=-1) / vmax
        fits = live & (coef_peak <= 1.0)
        np.testing.assert_allclose(got[fits], want[fits], rtol=0, atol=1e-14 * (1 + vmax))
        np.testing.assert_allclose(s[live & (coef_peak > 1.0)],
                                   1.0 / coef_peak[live & (coef_peak > 1.0)], rtol=1e-12)


@pytest.mark.parametrize("name, m, planar", MODELS)
def test_projector_is_orthogonal_projector_on_allowed_directions(name, m, planar):
    model = build(m, planar)
    rng = np.random.default_rng(0)
    for i, mi in enumerate(np.array(m)):
        P = model.projector[i]
        np.testing.assert_allclose(P @ P, P, atol=1e-15)
        np.testing.assert_array_equal(P, P.T)
        assert np.linalg.matrix_rank(P) == 3 - mi
        np.testing.assert_allclose(P @ model.allowed[i], model.allowed[i], atol=1e-15)
        np.testing.assert_allclose(P @ model.forbidden[i], 0.0, atol=1e-15)
        # P x is the closest allowed vector to x: x - P x is orthogonal to the allowed space
        x = rng.normal(size=3)
        np.testing.assert_allclose(model.allowed[i].T @ (x - P @ x), 0.0, atol=1e-15)
