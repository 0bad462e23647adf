"""synergies.py: the basis record, canonical signs, fitting edge cases and the projector's exact maps."""

import hashlib
import json
from importlib import resources

import numpy as np
import pytest

from synteleop.synergies import (
    SynergyBasis,
    SynergyProjector,
    canonical_signs,
    default_basis,
    fit_synergies,
    reconstruction_rmse,
)


def _data(n=60, d=5, seed=1):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) @ rng.normal(size=(3, d)) + 0.1 * rng.normal(size=(n, d)) + rng.normal(size=d)


def _basis(d=3, r=2, **kw):
    V = np.linalg.qr(np.random.default_rng(0).normal(size=(d, r)))[0]
    args = dict(
        joint_names=tuple(f"j{i}" for i in range(d)),
        mean=np.arange(d, dtype=float),
        V=V,
        vaf=np.full(r, 1.0 / r),
        centered=True,
        num_samples=10,
    )
    args.update(kw)
    return SynergyBasis(**args)


# The record ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw",
    [dict(mean=np.zeros(2)), dict(mean=np.zeros((3, 1))), dict(V=np.zeros(3)), dict(V=np.zeros((4, 2)))],
)
def test_inconsistent_mean_or_V_is_rejected(kw):
    with pytest.raises(ValueError, match="^inconsistent basis: 3 joints, mean "):
        _basis(**kw)


def test_vaf_must_match_the_columns_of_V():
    with pytest.raises(ValueError) as exc:
        _basis(vaf=np.ones(3))
    assert str(exc.value) == "VAF has shape (3,), V has 2 columns"


def test_num_joints_and_cumulative_vaf():
    b = _basis(d=4, r=3, vaf=np.array([0.5, 0.3, 0.2]))
    assert b.num_joints == 4
    np.testing.assert_allclose(b.cumulative_vaf, [0.5, 0.8, 1.0], rtol=0, atol=1e-15)


def test_basis_id_is_the_name_and_a_hash_of_V_and_the_mean():
    b = _basis(provenance={"name": "demo"})
    digest = hashlib.sha1(np.ascontiguousarray(b.V).tobytes() + b.mean.tobytes()).hexdigest()
    assert b.basis_id == f"demo-{digest[:8]}"
    assert _basis().basis_id == f"basis-{digest[:8]}"
    # Another mean or another V: another id.
    assert _basis(mean=np.array([0.0, 1.0, 2.5])).basis_id != _basis().basis_id
    assert _basis(V=-_basis().V).basis_id != _basis().basis_id
    # V in Fortran order hashes as its C-ordered values.
    assert _basis(V=np.asfortranarray(_basis().V)).basis_id == _basis().basis_id


def test_to_dict_is_plain_json_types():
    b = _basis(num_samples=np.int64(12), provenance={"name": "x"})
    d = b.to_dict()
    assert d == {
        "joint_names": ["j0", "j1", "j2"],
        "mean": [0.0, 1.0, 2.0],
        "V": b.V.tolist(),
        "vaf": [0.5, 0.5],
        "centered": True,
        "num_samples": 12,
        "provenance": {"name": "x"},
    }
    assert type(d["num_samples"]) is int
    json.dumps(d)


def test_from_dict_converts_types_and_defaults_the_provenance():
    d = _basis(centered=False).to_dict()
    del d["provenance"]
    d["num_samples"] = "10"
    d["centered"] = 0
    d["mean"] = [0, 1, 2]
    d["V"] = [[1, 0], [0, 1], [0, 0]]  # a hand-written basis with integer entries
    d["vaf"] = [1, 0]
    b = SynergyBasis.from_dict(d)
    assert b.provenance == {}
    assert b.centered is False
    assert b.num_samples == 10 and type(b.num_samples) is int
    assert b.joint_names == ("j0", "j1", "j2")
    for a in (b.mean, b.V, b.vaf):
        assert a.dtype == np.float64
    np.testing.assert_array_equal(b.mean, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(b.V, [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    back = SynergyBasis.from_dict({**d, "centered": 1, "provenance": {"name": "p"}})
    assert back.centered is True and back.provenance == {"name": "p"}


def test_save_writes_the_packaged_file_byte_for_byte(tmp_path):
    # The packaged default basis is what save() writes: indent 1, a final newline.
    packaged = resources.files("synteleop.data").joinpath("default_synergies.json").read_bytes()
    default_basis().save(tmp_path / "b.json")
    assert (tmp_path / "b.json").read_bytes() == packaged
    assert packaged.endswith(b"}\n")


# canonical_signs ----------------------------------------------------------------------------------------


def test_canonical_signs_flip_each_column_by_its_largest_entry():
    V = np.array([[0.1, -0.2, 0.0], [-0.9, 0.1, 0.0], [0.3, 0.15, 0.0]])
    out = canonical_signs(V)
    np.testing.assert_array_equal(out[:, 0], -V[:, 0])  # largest |entry| -0.9: flipped
    np.testing.assert_array_equal(out[:, 1], -V[:, 1])  # -0.2: flipped
    np.testing.assert_array_equal(canonical_signs(-V)[:, :2], out[:, :2])
    # An all-zero column stays zero (not NaN).
    np.testing.assert_array_equal(out[:, 2], 0.0)
    assert np.isfinite(out).all()


# fit_synergies -------------------------------------------------------------------------------------------


def test_fit_one_joint_is_allowed():
    b = fit_synergies(np.array([[1.0], [2.0], [4.0]]))
    np.testing.assert_array_equal(b.V, [[1.0]])
    np.testing.assert_array_equal(b.vaf, [1.0])
    assert b.joint_names == ("q0",)


@pytest.mark.parametrize("shape", [(1, 3), (0, 2), (4, 0), (5,), (2, 2, 2)])
def test_fit_rejects_bad_shapes_with_the_shape(shape):
    with pytest.raises(ValueError) as exc:
        fit_synergies(np.zeros(shape))
    assert str(exc.value) == f"X must be (n >= 2, d >= 1), got {shape}"


def test_fit_rejects_non_finite_with_the_full_message():
    with pytest.raises(ValueError) as exc:
        fit_synergies(np.array([[1.0, np.inf], [2.0, 3.0]]))
    assert str(exc.value) == "X contains NaN or inf; remove or impute those samples first"


def test_fit_checks_the_number_of_joint_names():
    with pytest.raises(ValueError) as exc:
        fit_synergies(np.zeros((4, 2)), ["a", "b", "c"])
    assert str(exc.value) == "3 joint names for 2 columns"
    assert fit_synergies(_data(d=2), ["a", "b"]).joint_names == ("a", "b")
    assert fit_synergies(_data(d=3)).joint_names == ("q0", "q1", "q2")


def test_fit_records_the_centring_the_sample_count_and_a_copy_of_the_provenance():
    X = _data()
    prov = {"name": "t"}
    b = fit_synergies(X, provenance=prov)
    prov["name"] = "changed"
    assert b.provenance == {"name": "t"}
    assert b.centered is True and b.num_samples == 60
    np.testing.assert_allclose(b.mean, X.mean(axis=0), rtol=0, atol=1e-14)
    raw = fit_synergies(X, center=False)
    assert raw.centered is False
    np.testing.assert_array_equal(raw.mean, np.zeros(5))
    assert fit_synergies(X).provenance == {}


def test_fit_vaf_is_the_normalised_squared_singular_values():
    X = _data()
    b = fit_synergies(X)
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    np.testing.assert_allclose(b.vaf, s**2 / np.sum(s**2), rtol=1e-12)
    assert b.vaf.sum() == pytest.approx(1.0, abs=1e-14)
    # Columns orthonormal, signs canonical.
    np.testing.assert_allclose(b.V.T @ b.V, np.eye(5), atol=1e-12)
    assert np.all(b.V[np.argmax(np.abs(b.V), axis=0), np.arange(5)] > 0)


def test_fewer_samples_than_joints_gives_n_synergies():
    X = _data(n=3, d=6)
    b = fit_synergies(X, center=False)
    assert b.V.shape == (6, 3) and b.vaf.shape == (3,)
    np.testing.assert_allclose(b.projector(3).reconstruct(X), X, atol=1e-12)


def test_fit_works_in_double_precision_whatever_the_input():
    X = _data().astype(np.float32)
    single = fit_synergies(X)
    double = fit_synergies(X.astype(np.float64))
    assert single.mean.dtype == np.float64 and single.V.dtype == np.float64
    np.testing.assert_array_equal(single.V, double.V)
    np.testing.assert_array_equal(single.vaf, double.vaf)
    # Nested lists of ints are numbers too.
    ints = fit_synergies([[1, 2], [3, 5], [4, 4]])
    np.testing.assert_array_equal(ints.V, fit_synergies(np.array([[1.0, 2.0], [3.0, 5.0], [4.0, 4.0]])).V)


# SynergyProjector -----------------------------------------------------------------------------------------


def test_projector_arguments_are_checked_with_clear_messages():
    b = fit_synergies(_data())
    with pytest.raises(ValueError) as exc:
        SynergyProjector(b, 1, "sideways")
    assert str(exc.value) == "mode must be one of ('linear', 'centred'), got 'sideways'"
    for k in (-1, 6):
        with pytest.raises(ValueError) as exc:
            SynergyProjector(b, k)
        assert str(exc.value) == f"k must be in 0..5, got {k}"
    p = SynergyProjector(b, 5, "centred")
    assert (p.k, p.mode, p.basis) == (5, "centred", b)
    assert SynergyProjector(b, 2).mode == "linear"
    assert b.projector(3).mode == "linear" and b.projector(3, "centred").mode == "centred"
    assert type(SynergyProjector(b, np.int64(2)).k) is int


@pytest.mark.parametrize("mode", ["linear", "centred"])
def test_k_zero_is_the_identity_with_no_coefficients(mode):
    b = fit_synergies(_data())
    p = b.projector(0, mode)
    q = _data(n=4, seed=7)
    np.testing.assert_array_equal(p.reconstruct(q), q)
    assert p.coefficients(q).shape == (4, 0)
    r = p.project(q[0])
    assert r.residual == 0.0 and r.coefficients.shape == (0,)


def test_linear_projection_is_least_squares_through_the_origin():
    b = fit_synergies(_data())
    p = b.projector(2, "linear")
    q = _data(n=3, seed=9)
    Vk = b.V[:, :2]
    np.testing.assert_allclose(p.coefficients(q), q @ Vk, rtol=0, atol=1e-13)
    np.testing.assert_allclose(p.reconstruct(q), q @ Vk @ Vk.T, rtol=0, atol=1e-13)


def test_centred_projection_is_about_the_mean():
    b = fit_synergies(_data())
    p = b.projector(2, "centred")
    q = _data(n=3, seed=9)
    Vk = b.V[:, :2]
    np.testing.assert_allclose(p.coefficients(q), (q - b.mean) @ Vk, rtol=0, atol=1e-13)
    np.testing.assert_allclose(p.reconstruct(q), b.mean + (q - b.mean) @ Vk @ Vk.T, rtol=0, atol=1e-13)


@pytest.mark.parametrize("mode", ["linear", "centred"])
def test_project_returns_coefficients_reconstruction_and_residual(mode):
    b = fit_synergies(_data())
    p = b.projector(2, mode)
    q = [0.3, -1.0, 2.0, 0.5, 1.5]
    r = p.project(q)
    np.testing.assert_array_equal(r.coefficients, p.coefficients(np.array(q)))
    np.testing.assert_array_equal(r.reconstruction, p.reconstruct(np.array(q)))
    assert r.residual == float(np.linalg.norm(np.array(q) - r.reconstruction))
    assert r.residual > 0.01


def test_reconstruction_rmse_is_the_rms_over_every_entry_and_defaults_to_linear():
    X = _data()
    b = fit_synergies(X)
    out = reconstruction_rmse(b, X, [1, np.int64(2)])
    assert list(out) == [1, 2] and all(type(k) is int for k in out)
    for k in (1, 2):
        err = X - b.projector(k, "linear").reconstruct(X)
        assert out[k] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-14)
    centred = reconstruction_rmse(b, X, [1], "centred")
    assert centred[1] != pytest.approx(out[1], rel=1e-3)
    assert reconstruction_rmse(b, X.tolist(), [2]) == {2: out[2]}
