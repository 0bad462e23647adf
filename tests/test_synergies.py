"""Synergy fitting, the exact West & Hogan reproduction, projection properties, the default basis."""

import json

import numpy as np
import pytest

from synteleop.arrays_io import load_table, stack_subjects
from synteleop.joints import HUMAN_JOINT_NAMES, WEST_HOGAN_COLUMN_NAMES, west_hogan_to_ours
from synteleop.synergies import SynergyBasis, default_basis, fit_synergies, reconstruction_rmse

from .conftest import require_shared

WH = "data/synergies/west_hogan_2024"


def _random_data(n=400, d=6, seed=0):
    rng = np.random.default_rng(seed)
    latent = rng.normal(size=(n, 3)) * [3.0, 1.5, 0.5]
    return latent @ rng.normal(size=(3, d)) + 0.05 * rng.normal(size=(n, d)) + rng.normal(size=d) * 2


# The README: "VAF within 5e-15, V within 5e-13 up to sign". LAPACK's results depend on the CPU's kernels:
# measured at most 1.3e-15 and 7.3e-14 over OpenBLAS's SkylakeX, Zen, Haswell, Sandybridge, Nehalem and Prescott
# paths (OPENBLAS_CORETYPE; 7.8e-16 and 3.7e-14 natively on an Intel Xeon), so the bounds leave 4-7x for other hosts.
WH_VAF_ATOL, WH_V_ATOL = 5e-15, 5e-13


@pytest.mark.parametrize("task", ["R2G", "Manipulation"])
def test_reproduces_west_hogan_per_subject_exactly(task):
    X = load_table(require_shared(f"{WH}/X_{task}_bySubject.mat"))
    V = load_table(require_shared(f"{WH}/V_{task}_bySubject.mat"))
    VAF = load_table(require_shared(f"{WH}/VAF_{task}_bySubject.mat"))
    assert X.shape[1:] == (23, 7) and V.shape == (23, 23, 7) and VAF.shape == (23, 7)
    for s in range(X.shape[2]):
        basis = fit_synergies(X[:, :, s], WEST_HOGAN_COLUMN_NAMES, center=True)
        np.testing.assert_allclose(basis.vaf, VAF[:, s], rtol=0, atol=WH_VAF_ATOL)
        signs = np.sign(np.sum(basis.V * V[:, :, s], axis=0))
        np.testing.assert_allclose(basis.V * signs, V[:, :, s], rtol=0, atol=WH_V_ATOL)


def test_uncentred_svd_differs_from_the_published_files():
    X = load_table(require_shared(f"{WH}/X_R2G_bySubject.mat"))
    VAF = load_table(require_shared(f"{WH}/VAF_R2G_bySubject.mat"))
    raw = fit_synergies(X[:, :, 0], center=False)
    assert abs(raw.vaf[0] - VAF[0, 0]) > 0.05


def test_k_equal_d_reproduces_input_in_both_modes():
    X = _random_data()
    for center in (True, False):
        basis = fit_synergies(X, center=center)
        for mode in ("linear", "centred"):
            np.testing.assert_allclose(basis.projector(X.shape[1], mode).reconstruct(X), X, atol=1e-10)
            np.testing.assert_array_equal(basis.projector(0, mode).reconstruct(X), X)


def test_residual_decreases_monotonically_in_k():
    X = _random_data()
    basis = fit_synergies(X)
    for mode in ("linear", "centred"):
        errors = list(reconstruction_rmse(basis, X, range(0, X.shape[1] + 1), mode).values())[1:]
        assert all(a >= b - 1e-12 for a, b in zip(errors, errors[1:], strict=False)), errors
        assert errors[-1] < 1e-10


def test_linear_and_centred_projection_differ_as_expected():
    X = _random_data()
    basis = fit_synergies(X)
    lin, cen = basis.projector(1, "linear"), basis.projector(1, "centred")
    # Centred projection maps the mean onto itself; through the origin it does not.
    np.testing.assert_allclose(cen.reconstruct(basis.mean), basis.mean, atol=1e-12)
    assert np.linalg.norm(lin.reconstruct(basis.mean) - basis.mean) > 0.1
    # Through the origin: the reconstruction lies in span(V_1); centred: in mean + span(V_1).
    v1 = basis.V[:, 0]
    r = lin.reconstruct(X[0])
    np.testing.assert_allclose(r, v1 * (v1 @ X[0]), atol=1e-12)
    # For data centred on the mean, the centred projection has the lower error.
    assert reconstruction_rmse(basis, X, [1], "centred")[1] < reconstruction_rmse(basis, X, [1], "linear")[1]


def test_projection_returns_coefficients_and_residual():
    X = _random_data()
    basis = fit_synergies(X)
    p = basis.projector(2, "centred").project(X[3])
    assert p.coefficients.shape == (2,)
    np.testing.assert_allclose(basis.mean + basis.V[:, :2] @ p.coefficients, p.reconstruction, atol=1e-12)
    assert p.residual == pytest.approx(np.linalg.norm(X[3] - p.reconstruction))


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        fit_synergies(np.array([[1.0, np.nan], [2.0, 3.0]]))
    with pytest.raises(ValueError, match=r"\(n >= 2"):
        fit_synergies(np.zeros((1, 3)))
    basis = fit_synergies(_random_data())
    with pytest.raises(ValueError, match="k must be"):
        basis.projector(99)
    with pytest.raises(ValueError, match="mode"):
        basis.projector(1, "sideways")


def test_basis_save_load_is_exact(tmp_path):
    basis = fit_synergies(_random_data(), provenance={"name": "t"})
    basis.save(tmp_path / "b.json")
    back = SynergyBasis.load(tmp_path / "b.json")
    np.testing.assert_array_equal(back.V, basis.V)
    np.testing.assert_array_equal(back.mean, basis.mean)
    assert back.basis_id == basis.basis_id


def test_default_basis_is_our_twenty_joints_with_provenance():
    basis = default_basis()
    assert basis.joint_names == HUMAN_JOINT_NAMES
    assert "10.5281/zenodo.14532969" in basis.provenance["citation"]
    assert basis.provenance["command"].startswith("synteleop synergies fit X_R2G_bySubject.mat")
    np.testing.assert_allclose(basis.V.T @ basis.V, np.eye(20), rtol=0, atol=1e-13)  # measured 1.6e-15
    assert 0.4 < basis.vaf[0] < 0.7


def _assert_same_document(a, b, tolerance: float, path: str = "") -> None:
    """Equal JSON documents, floats within tolerance."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for key in a:
            _assert_same_document(a[key], b[key], tolerance, f"{path}/{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same_document(x, y, tolerance, f"{path}[{i}]")
    elif isinstance(a, float):
        assert isinstance(b, float | int) and abs(a - b) <= tolerance, (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_default_basis_regenerates_from_the_shared_data(tmp_path):
    # The committed basis is what its recorded command computes. LAPACK's SVD picks code paths by CPU, so on
    # another host the last bits differ (8e-14 measured in V between two x86-64 hosts, hence 1e-12); every other byte, and
    # a second run on one machine, are identical.
    import json

    from synteleop import cli
    from synteleop.tools.synergies_tool import DEFAULT_BASIS_PATH, default_basis_command

    source = require_shared(f"{WH}/X_R2G_bySubject.mat")
    outs = [tmp_path / "a.json", tmp_path / "b.json"]
    for out in outs:
        assert cli.main(["synergies", *default_basis_command(source), "--out", str(out)]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    _assert_same_document(json.loads(outs[0].read_text()), json.loads(DEFAULT_BASIS_PATH.read_text()), 1e-12)


def test_west_hogan_conversion_selects_and_signs():
    row = np.arange(1.0, 24.0)
    ours = west_hogan_to_ours(row[None, :])[0]
    assert ours[0] == -1.0  # T Rot, negated
    assert ours[1] == 4.0  # T ABD, kept
    assert ours[2] == -2.0 and ours[3] == -3.0  # T MCP, T IP flexion negated
    assert ours[4] == -5.0 and ours[7] == 8.0  # I MCP negated, I ABD kept
    with pytest.raises(ValueError):
        west_hogan_to_ours(np.zeros((2, 20)))


def test_stack_subjects_and_per_subject_centring():
    x = np.stack([np.full((3, 2), 1.0), np.full((3, 2), 5.0)], axis=2)
    assert stack_subjects(x).shape == (6, 2)
    np.testing.assert_array_equal(stack_subjects(x, center_each=True), 0.0)


def test_synergies_fit_cli_json(tmp_path, capsys):
    from synteleop import cli

    np.savez(tmp_path / "x.npz", angles=_random_data())
    assert cli.main(["synergies", "fit", str(tmp_path / "x.npz"), "--json", "--plot", str(tmp_path / "v.png")]) == 0
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(data) == {"vaf", "cumulative_vaf", "num_samples", "num_joints"}
    assert data["num_samples"] == 400 and data["num_joints"] == 6
    assert data["cumulative_vaf"][-1] == pytest.approx(1.0)
    assert (tmp_path / "v.png").stat().st_size > 10_000


def test_synergies_fit_cli_missing_file_is_a_clear_error(capsys):
    from synteleop import cli

    assert cli.main(["synergies", "fit", "/nonexistent/x.mat"]) == 2
    assert "no such file" in capsys.readouterr().err
