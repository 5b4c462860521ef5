#!/usr/bin/env python3
"""The paper's offline protocol (`knr sim`) written the straightforward numpy way: the baseline
of the offline-speed benchmark (launch_scripts/bench_offline.sh). Not a test, not shipped.

Same algorithm, same settings, read from the same params file:
- plant: the built-in model's ODE (van_der_pol, overhead_crane, diff_drive), RK4 with
  `plant.substeps` sub-steps per control period, the command held over the period;
- KNR: `koopman.trials` trials of `trial_s` from uniform random states in the trial box with a
  uniform random input in the explore box at every step (the trials integrated together, as
  numpy arrays), lifted by the basis expressions, EDMD by ridge-regularised normal equations on
  RMS-scaled regressors (eigh, as knr does), the spectral radius of A, horizon maps
  P = A^M, Q = sum_{i<M} A^i B; predictions g = C (P phi(x,u) + Q u), dg/du = C (P dphi/du + Q)
  (dphi/du by forward difference: the bases are affine in u, so it is exact up to rounding);
- NR: RK4 look-ahead on the true plant in steps of dt, dg/du by forward differences of
  look-aheads (`finite_difference`) or the sensitivity ODE integrated beside the state;
- the law u+ = clip(u + dt alpha J^-1 (r(t+T) - g)), damped least squares when J is singular;
- MSE of the outputs against r(t) over the whole run and over t >= settle_s.

The random numbers are numpy's (PCG64, seed = run index), not knr's ChaCha8, so KNR's MSE
agrees with `knr sim` in distribution, not run by run; NR has no randomness and agrees to
rounding (the benchmark prints both, as the check that this is the same algorithm).

    python3 launch_scripts/offline_numpy.py CONFIG.yaml [--runs N] [--method nr|knr|both] [--json F]
"""
import argparse
import json
import math
import re
import time

import numpy as np
import yaml

FUNCS = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
    "sqrt": np.sqrt, "abs": np.abs, "tanh": np.tanh, "atan2": np.arctan2,
    "pi": math.pi, "_if": lambda c, a, b: a if c else b,
}


def compile_exprs(srcs, names):
    """Expression sources over `names` to one Python function returning a list."""
    body = ", ".join(re.sub(r"\bif\(", "_if(", s.replace("^", "**")) for s in srcs)
    return eval(f"lambda {', '.join(names)}: [{body}]", dict(FUNCS))


def plant_f(model, p):
    """The built-in plant's ODE dx = f(x, u); x is (..., n), u is (..., m)."""
    if model == "van_der_pol":
        mu = p.get("mu", 1.0)
        def f(x, u):
            x1, x2 = x[..., 0], x[..., 1]
            return _stack([x2, -x1 + mu * (1 - x1 ** 2) * x2 + u[..., 0]])
        return f, None
    if model == "overhead_crane":
        M, m, l, g = p.get("M", 6.5), p.get("m", 0.5), p.get("l", 0.75), p.get("g", 9.81)
        def f(x, u):
            s, c, w = np.sin(x[..., 2]), np.cos(x[..., 2]), x[..., 3]
            xdd = (u[..., 0] + m * s * (l * w * w + g * c)) / (M + m * s * s)
            return _stack([x[..., 1], xdd, w, -(c * xdd + g * s) / l])
        return f, None
    if model == "diff_drive":
        rho, D = p.get("rho", 0.1), p.get("D", 0.4)
        def f(x, u):
            s, c = np.sin(x[..., 2]), np.cos(x[..., 2])
            v = 0.5 * rho * (u[..., 0] + u[..., 1])
            return _stack([v * c, v * s, rho / D * (u[..., 1] - u[..., 0])])
        def jac(x, u):
            s, c = np.sin(x[2]), np.cos(x[2])
            v = 0.5 * rho * (u[0] + u[1])
            fx = np.array([[0, 0, -v * s], [0, 0, v * c], [0, 0, 0]])
            k = 0.5 * rho
            fu = np.array([[k * c, k * c], [k * s, k * s], [-rho / D, rho / D]])
            return fx, fu
        return f, jac
    raise SystemExit(f"no numpy model for plant.model {model}")


def _stack(cols):
    """The columns of f: one small array for one state, stacked on the last axis for a batch."""
    return np.array(cols) if np.ndim(cols[0]) == 0 else np.stack(cols, axis=-1)


def rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def advance(f, x, u, dt, substeps):
    h = dt / substeps
    for _ in range(substeps):
        x = rk4(f, x, u, h)
    return x


class Setup:
    def __init__(self, cfg):
        pl, ct, kp = cfg["plant"], cfg["controller"], cfg["koopman"]
        self.states = {"van_der_pol": ["x1", "x2"], "overhead_crane": ["x", "xdot", "theta", "thetadot"],
                       "diff_drive": ["x", "y", "theta"]}[pl["model"]]
        self.inputs = {"van_der_pol": ["u1"], "overhead_crane": ["F"], "diff_drive": ["wL", "wR"]}[pl["model"]]
        self.f, self.jac = plant_f(pl["model"], pl.get("params", {}))
        self.substeps = pl.get("substeps", 4)
        self.x0 = np.array(pl["initial_state"], float)
        self.dt = 1.0 / ct.get("rate_hz", 100.0)
        self.T = ct.get("horizon_s", 0.15)
        self.alpha = ct.get("alpha", 20.0)
        self.umin, self.umax = np.array(ct["u_min"], float), np.array(ct["u_max"], float)
        self.settle = ct.get("settle_s", 2.0)
        self.derivative = ct.get("nr_derivative", "finite_difference")
        self.damping = ct.get("damping", 1e-3)
        self.out = compile_exprs(ct["outputs"], self.states)
        self.ref = compile_exprs(ct["reference"], ["t"])
        self.basis_src = kp["basis"]
        self.basis = compile_exprs(kp["basis"], self.states + self.inputs)
        self.ridge = kp.get("ridge", 1e-8)
        self.trials, self.trial_s = kp.get("trials", 10), kp.get("trial_s", 2.0)
        self.tx = (np.array(kp["trial_x_min"], float), np.array(kp["trial_x_max"], float))
        self.tu = (np.array(kp["explore_u_min"], float), np.array(kp["explore_u_max"], float))
        self.tf = cfg["sim"]["tf_s"]
        self.n, self.m = len(self.states), len(self.inputs)
        # outputs that are states are read from the lifted state (its first n coordinates)
        self.out_rows = [self.states.index(o) for o in ct["outputs"]]

    def lift(self, x, u):
        """phi(x, u) for x (..., n), u (..., m) -> (..., N)."""
        cols = self.basis(*[x[..., i] for i in range(self.n)], *[u[..., j] for j in range(self.m)])
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.stack([np.broadcast_to(np.asarray(c, float), shape) for c in cols], axis=-1)


def identify(s, rng):
    steps = max(1, round(s.trial_s / s.dt))
    x = rng.uniform(s.tx[0], s.tx[1], size=(s.trials, s.n))
    xs, us = [x], []
    for _ in range(steps):
        u = rng.uniform(s.tu[0], s.tu[1], size=(s.trials, s.m))
        x = advance(s.f, x, u, s.dt, s.substeps)
        us.append(u)
        xs.append(x)
    X, U = np.array(xs), np.array(us)          # (steps+1, trials, n), (steps, trials, m)
    Z = s.lift(X[:-1], U).reshape(-1, len(s.basis_src))
    Zn = s.lift(X[1:], U).reshape(-1, len(s.basis_src))
    W = np.hstack([Z, U.reshape(-1, s.m)])
    K = W.shape[0]
    scale = np.sqrt((W ** 2).sum(0) / K)
    scale[~(scale > 0)] = 1.0
    Ws = W / scale
    lam, V = np.linalg.eigh(Ws.T @ Ws / K)
    theta = (Zn.T @ Ws / K) @ (V / (lam + s.ridge)) @ V.T / scale
    N = Z.shape[1]
    A, B = theta[:, :N], theta[:, N:]
    _ = np.max(np.abs(np.linalg.eigvals(A)))  # the fit's spectral radius, as knr reports it
    M = max(1, round(s.T / s.dt))
    P = np.linalg.matrix_power(A, M)
    S = np.eye(N)
    for _ in range(1, M):
        S = np.eye(N) + A @ S
    return P, S @ B


def knr_predictor(s, P, Q):
    rows = s.out_rows
    d = 1e-7
    def predict(x, u):
        z = s.lift(x, u)
        dz = np.stack([(s.lift(x, u + d * e) - z) / d for e in np.eye(s.m)], axis=-1)
        return (P[rows] @ z + Q[rows] @ u), (P[rows] @ dz + Q[rows])
    return predict, s.T


def nr_predictor(s):
    M = max(1, round(s.T / s.dt))
    h = s.T / M
    def look(x, u):
        for _ in range(M):
            x = rk4(s.f, x, u, h)
        return x
    def fd(x, u):
        # the nominal and the m perturbed look-aheads integrated together
        delta = 1e-7 * np.maximum(np.abs(u), 1.0)
        ub = np.vstack([u, u + np.diag(delta)])
        xb = look(np.tile(x, (s.m + 1, 1)), ub)
        gb = np.array([s.out(*xi) for xi in xb])
        return gb[0], ((gb[1:] - gb[0]) / delta[:, None]).T
    def sens(x, u):
        S = np.zeros((s.n, s.m))
        def fa(y, u):
            xs, S = y[:s.n], y[s.n:].reshape(s.n, s.m)
            fx, fu = s.jac(xs, u)
            return np.concatenate([s.f(xs, u), (fx @ S + fu).ravel()])
        y = np.concatenate([x, S.ravel()])
        for _ in range(M):
            y = rk4(fa, y, u, h)
        return y[:s.n][s.out_rows], y[s.n:].reshape(s.n, s.m)[s.out_rows]
    return (fd if s.derivative == "finite_difference" else sens), M * h


def step(s, predict, T, t, x, u):
    g, J = predict(x, u)
    e = np.array(s.ref(t + T)) - g
    if J.shape[0] == J.shape[1] and np.linalg.cond(J) < 1e12:
        du = np.linalg.solve(J, e)
    else:
        lam2 = s.damping ** 2 * (J ** 2).sum() / J.shape[0]
        du = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(J.shape[0]), e)
    return np.clip(u + s.dt * s.alpha * du, s.umin, s.umax)


def closed_loop(s, predict, T):
    x = s.x0.copy()
    u = np.clip(np.zeros(s.m), s.umin, s.umax)
    total = settled = 0.0
    count = count_settled = 0
    for k in range(round(s.tf / s.dt)):
        t = k * s.dt
        err = float(((np.array(s.out(*x)) - np.array(s.ref(t))) ** 2).sum())
        if not math.isfinite(err):
            return math.inf, math.inf
        total += err
        count += 1
        if t >= s.settle - 1e-9:
            settled += err
            count_settled += 1
        u = step(s, predict, T, t, x, u)
        x = advance(s.f, x, u, s.dt, s.substeps)
    return total / count, settled / max(count_settled, 1)


def run(s, method, seed):
    rng = np.random.default_rng(seed)
    if method == "knr":
        predict, T = knr_predictor(s, *identify(s, rng))
    else:
        predict, T = nr_predictor(s)
    return closed_loop(s, predict, T)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--method", choices=["nr", "knr", "both"], default="both")
    ap.add_argument("--tf", type=float, help="override sim.tf_s")
    ap.add_argument("--json")
    a = ap.parse_args()
    with open(a.config) as fh:
        cfg = yaml.safe_load(fh)["/**"]["ros__parameters"]
    if a.tf:
        cfg["sim"]["tf_s"] = a.tf
    s = Setup(cfg)
    rows = []
    for method in (["nr", "knr"] if a.method == "both" else [a.method]):
        mses, times = [], []
        for i in range(a.runs):
            t0 = time.perf_counter()
            mse, _ = run(s, method, i)
            times.append(time.perf_counter() - t0)
            mses.append(mse)
        rows.append({"method": method, "mse": float(np.mean(mses)), "time_s": float(np.mean(times)),
                     "runs": a.runs})
        print(f"{method}: MSE {rows[-1]['mse']:.4g}, {rows[-1]['time_s'] * 1e3:.1f} ms per run")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"results": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
