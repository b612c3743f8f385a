#!/usr/bin/env python3
"""Generate the scikit-learn reference fixture for `tests/gp_reference.rs`.

Writes `tests/fixtures/gp/sklearn_reference.json` (relative to the repository root, found
from this file's location). For each deterministic dataset it records

* `fixed`: predictions (mean, std with the white noise, latent std without it) and the log
  marginal likelihood under FIXED hyper-parameters (`optimizer=None`);
* `fitted`: hyper-parameters and log marginal likelihood after scikit-learn's default
  L-BFGS-B fit from the default start (`n_restarts_optimizer=0`), plus post-fit predictions.

Kernel: ConstantKernel(1.0, (1e-5, 1e5)) * RBF(1.0, (1e-2, 1e2)) + WhiteKernel(1e-2, (1e-4,
1e-1)), `normalize_y=True`, `alpha=1e-10` (the defaults of the Rust `GpConfig`).

Only needed to regenerate the fixture: `pip install scikit-learn`, then
`python3 scripts/gp_reference.py`. The Rust test never runs Python.
"""

import json
import pathlib

import numpy as np
import scipy
import sklearn
from scipy.linalg import solve_triangular
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

C_BOUNDS = (1e-5, 1e5)
LS_BOUNDS = (1e-2, 1e2)
NOISE_BOUNDS = (1e-4, 1e-1)
ALPHA = 1e-10


def make_kernel(c, length_scale, noise, fixed):
    cb = "fixed" if fixed else C_BOUNDS
    lb = "fixed" if fixed else LS_BOUNDS
    nb = "fixed" if fixed else NOISE_BOUNDS
    return ConstantKernel(c, cb) * RBF(length_scale, lb) + WhiteKernel(noise, nb)


def length_scale_arg(kind, values):
    values = np.asarray(values, dtype=float)
    return float(values[0]) if kind == "isotropic" else values


def latent_std(gpr, x_test):
    """Posterior std of the latent function (the WhiteKernel term left out of the diagonal)."""
    signal = gpr.kernel_.k1
    k_trans = gpr.kernel_(x_test, gpr.X_train_)
    v = solve_triangular(gpr.L_, k_trans.T, lower=True, check_finite=False)
    var = signal.diag(x_test) - np.einsum("ij,ji->i", v.T, v)
    var = np.clip(var, 0.0, None) * gpr._y_train_std**2
    return np.sqrt(var)


def record(gpr, x_test):
    mean, std = gpr.predict(x_test, return_std=True)
    return {
        "mean": mean.tolist(),
        "std": std.tolist(),
        "std_latent": latent_std(gpr, x_test).tolist(),
        "log_marginal_likelihood": float(gpr.log_marginal_likelihood_value_),
    }


def hyper_of(kernel, kind):
    ls = np.atleast_1d(kernel.k1.k2.length_scale).astype(float).tolist()
    return {
        "signal_variance": float(kernel.k1.k1.constant_value),
        "length_scales": ls if kind == "ard" else ls[:1],
        "noise_variance": float(kernel.k2.noise_level),
    }


def case(name, kind, x, y, fixed_hyper, n_test, seed, note):
    d = x.shape[1]
    rng = np.random.RandomState(seed + 1000)
    x_test = rng.uniform(-0.1, 1.1, size=(n_test, d))

    fixed_kernel = make_kernel(
        fixed_hyper["signal_variance"],
        length_scale_arg(kind, fixed_hyper["length_scales"]),
        fixed_hyper["noise_variance"],
        fixed=True,
    )
    gpr_fixed = GaussianProcessRegressor(
        kernel=fixed_kernel, alpha=ALPHA, normalize_y=True, optimizer=None
    ).fit(x, y)

    start_ls = 1.0 if kind == "isotropic" else np.ones(d)
    gpr_fit = GaussianProcessRegressor(
        kernel=make_kernel(1.0, start_ls, 1e-2, fixed=False),
        alpha=ALPHA,
        normalize_y=True,
        n_restarts_optimizer=0,
    ).fit(x, y)

    return {
        "name": name,
        "note": note,
        "kernel": kind,
        "x": x.tolist(),
        "y": y.tolist(),
        "x_test": x_test.tolist(),
        "fixed": {"hyperparameters": fixed_hyper, **record(gpr_fixed, x_test)},
        "fitted": {"hyperparameters": hyper_of(gpr_fit.kernel_, kind), **record(gpr_fit, x_test)},
    }


def main():
    cases = []

    rng = np.random.RandomState(1)
    x = np.sort(rng.uniform(0.0, 1.0, size=(8, 1)), axis=0)
    y = 2.0 + 3.0 * np.sin(6.0 * x[:, 0]) + 0.1 * rng.normal(size=8)
    cases.append(
        case(
            "1d_8",
            "ard",
            x,
            y,
            {"signal_variance": 1.5, "length_scales": [0.3], "noise_variance": 0.02},
            20,
            1,
            "1-D, 8 noisy points of a sine",
        )
    )

    rng = np.random.RandomState(2)
    x = rng.uniform(0.0, 1.0, size=(30, 3))
    y = np.sin(3.0 * x[:, 0]) + x[:, 1] * x[:, 2] + 0.05 * rng.normal(size=30)
    cases.append(
        case(
            "3d_30_isotropic",
            "isotropic",
            x,
            y,
            {"signal_variance": 0.8, "length_scales": [0.5], "noise_variance": 0.05},
            20,
            2,
            "3-D, 30 points, isotropic RBF",
        )
    )

    rng = np.random.RandomState(3)
    x = rng.uniform(0.0, 1.0, size=(60, 3))
    y = 10.0 * np.sin(4.0 * x[:, 0]) * np.cos(2.0 * x[:, 1]) - 5.0 + 0.1 * rng.normal(size=60)
    cases.append(
        case(
            "3d_60_ard_irrelevant",
            "ard",
            x,
            y,
            {"signal_variance": 2.0, "length_scales": [0.3, 0.6, 5.0], "noise_variance": 0.01},
            20,
            3,
            "3-D, 60 points, ARD; the third dimension is irrelevant (its length scale "
            "goes to the upper bound)",
        )
    )

    rng = np.random.RandomState(4)
    x = rng.uniform(0.0, 1.0, size=(20, 2))
    y = np.sin(2.0 * x[:, 0]) + np.cos(3.0 * x[:, 1])
    cases.append(
        case(
            "2d_20_noise_lower_bound",
            "ard",
            x,
            y,
            {"signal_variance": 1.0, "length_scales": [0.7, 0.4], "noise_variance": 1e-3},
            20,
            4,
            "2-D, 20 noise-free points; the noise level hits its lower bound 1e-4",
        )
    )

    rng = np.random.RandomState(5)
    x = np.sort(rng.uniform(0.0, 1.0, size=(40, 1)), axis=0)
    y = np.sin(2.0 * np.pi * x[:, 0]) + 0.4 * rng.normal(size=40)
    cases.append(
        case(
            "1d_40_noise_upper_bound",
            "ard",
            x,
            y,
            {"signal_variance": 0.5, "length_scales": [0.2], "noise_variance": 0.1},
            20,
            5,
            "1-D, 40 points with heavy noise; the noise level hits its upper bound 1e-1",
        )
    )

    out = {
        "generator": "scripts/gp_reference.py",
        "sklearn_version": sklearn.__version__,
        "numpy_version": np.__version__,
        "scipy_version": scipy.__version__,
        "config": {
            "signal_variance_bounds": list(C_BOUNDS),
            "length_scale_bounds": list(LS_BOUNDS),
            "noise_variance_bounds": list(NOISE_BOUNDS),
            "alpha": ALPHA,
            "normalize_y": True,
        },
        "cases": cases,
    }
    root = pathlib.Path(__file__).resolve().parent.parent
    path = root / "tests" / "fixtures" / "gp" / "sklearn_reference.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    for c in cases:
        f = c["fitted"]
        print(c["name"], f["hyperparameters"], "lml", f["log_marginal_likelihood"])


if __name__ == "__main__":
    main()
