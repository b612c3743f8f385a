#!/usr/bin/env python3
"""Peer comparison: cocoa's `allocation-ucb` (over HTTP) against Optuna's TPE and GP samplers.

Run by hand, not in CI. From the repository root, with a release build of cocoa
(`cargo build --release --locked`) and the Python packages of
`scripts/requirements-peers.txt` in a virtualenv:

    python3 scripts/peers.py                                   # all methods, 3 rounds x 200 trials
    python3 scripts/peers.py --problems data/heldout-problems.json --rounds 1 --trials 20 \
        --methods allocation-ucb,tpe,gp --only gen-20261213-0-gaussian-bump-M2S5U3 --out OUT

Protocol (the same for every method): per problem and round a budget of `--trials` trials; a
trial's reward of task m is its expected reward (computed here from the problem file, the
formulas of `src/sim/problem.rs`) plus N(0, noise_sd[m]^2). The noise of trial j of a
(problem, round) is the same draw for every method (common random numbers, seeded by
(--seed, problem index, round)). cocoa sees the per-task rewards (its API takes them); Optuna
maximises the noisy total (a scalar: it has no per-task channel).

Metrics: BUR@t = best noise-free expected total among the first t trials' allocations / the
problem's `exhaustive_optimum.total`; CMR@t = sum over the first t trials of
(1 - expected_total / optimum); seconds per suggestion (cocoa: the HTTP ask, round trip
included; Optuna: `study.ask` with every parameter sampled).

Encodings:
- `allocation-ucb`: a cocoa mission per (problem, round) on a daemon this script starts
  (`cocoa serve --no-auth` on a free loopback port, a throw-away SQLite file), strategy
  `allocation-ucb` with its defaults, `horizon` = the budget, `seed` per (problem, round).
- `tpe`, `gp`: one categorical parameter per robot, choices 0..M-1 (the task) or M (idle), so
  every sample is a feasible allocation; `optuna.samplers.TPESampler(seed=...)` and
  `optuna.samplers.GPSampler(seed=...)`, other options at their defaults.

Results: `runs.csv` (one row per method, problem, round, trial), `summary.json`, `bur.svg`.
Runs already in `OUT/runs.csv` (same budget) are kept and not rerun, so several invocations
(e.g. the GP sampler with fewer rounds) add up into one summary; `--fresh` starts over.
"""

from __future__ import annotations

import argparse
import csv
import http.client
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
METHODS = ("allocation-ucb", "tpe", "gp")
FAMILIES = ("gaussian-bump", "threshold", "multimodal")
CSV_FIELDS = [
    "method", "problem", "family", "round", "trial", "budget", "allocation",
    "expected_total", "observed_total", "bur", "cmr", "suggest_seconds",
]


# ----------------------------------------------------------------------------------------------
# Ground truth (src/sim/problem.rs, module documentation)


def sigmoid(z: float) -> float:
    try:
        return 1.0 / (1.0 + math.exp(-z))
    except OverflowError:  # exp(-z) = inf, as in f64
        return 0.0


class Problem:
    """A problem of the file with its expected reward per task."""

    def __init__(self, index: int, spec: dict):
        self.index = index
        self.name: str = spec["name"]
        self.tasks: list[str] = spec["tasks"]
        self.traits: list[str] = spec["traits"]
        self.species: list[dict] = spec["species"]
        self.truth: dict = spec["ground_truth"]
        self.family: str = self.truth["kind"]
        self.noise_sd: list[float] = [float(v) for v in spec["noise_sd"]]
        if self.family not in FAMILIES:
            raise SystemExit(f"{self.name}: ground truth {self.family!r} is not supported here")
        opt = spec.get("exhaustive_optimum")
        if not opt:
            raise SystemExit(f"{self.name}: the file has no exhaustive_optimum (needed for BUR)")
        self.optimum: float = float(opt["total"])
        self.optimum_allocation: list[list[int]] = opt["allocation"]
        self.counts = [int(s["count"]) for s in self.species]
        self.q = [[float(v) for v in s["traits"]] for s in self.species]
        self.n_tasks, self.n_species, self.n_traits = (
            len(self.tasks), len(self.species), len(self.traits))

    def aggregate_row(self, row) -> list[float]:
        # Team::aggregate_row: per trait, sum over species of count * trait (in species order).
        out = []
        for u in range(self.n_traits):
            acc = 0.0
            for s in range(self.n_species):
                acc += float(row[s]) * self.q[s][u]
            out.append(acc)
        return out

    def task_reward(self, m: int, y: list[float]) -> float:
        t = self.truth
        if self.family == "gaussian-bump":
            var, mu = t["var"][m], t["mu"][m]
            det = 1.0
            for v in var:
                det *= v
            q = 0.0
            for yu, mu_u, v in zip(y, mu, var):
                q += (yu - mu_u) * (yu - mu_u) / v
            return t["scale"] / (2.0 * math.pi * math.sqrt(det)) * math.exp(-0.5 * q)
        if self.family == "threshold":
            met, excess = 1.0, 0.0
            for yu, need, width in zip(y, t["need"][m], t["width"][m]):
                if need > 0.0:
                    met *= sigmoid((yu - need) / width)
                    excess += max(yu - need, 0.0) / need
            penalty = t["penalty"][m] if t.get("penalty") is not None else 0.0
            return t["scale"][m] * met * math.exp(-penalty * excess)
        # multimodal
        total = 0.0
        for h, c, v in zip(t["height"][m], t["center"][m], t["var"][m]):
            q = 0.0
            for yu, cu, vu in zip(y, c, v):
                q += (yu - cu) * (yu - cu) / vu
            total += h * math.exp(-0.5 * q)
        return total

    def expected_rewards(self, allocation) -> list[float]:
        return [self.task_reward(m, self.aggregate_row(allocation[m])) for m in range(self.n_tasks)]

    def expected_total(self, allocation) -> float:
        total = 0.0
        for r in self.expected_rewards(allocation):
            total += r
        return total

    def check_feasible(self, allocation) -> None:
        assert len(allocation) == self.n_tasks, (self.name, allocation)
        for s in range(self.n_species):
            used = sum(int(allocation[m][s]) for m in range(self.n_tasks))
            assert 0 <= used <= self.counts[s], (self.name, allocation, s)
        assert all(int(x) >= 0 for row in allocation for x in row), (self.name, allocation)

    def verify(self) -> float:
        """Asserts that the reimplementation gives the file's exhaustive optimum total."""
        self.check_feasible(self.optimum_allocation)
        got = self.expected_total(self.optimum_allocation)
        err = abs(got - self.optimum)
        assert err <= 1e-9, (
            f"{self.name}: expected total at exhaustive_optimum.allocation is {got!r}, "
            f"the file says {self.optimum!r} (difference {err:.3e})")
        return err


def round_noise(problem: Problem, seed: int, rnd: int, trials: int) -> np.ndarray:
    """Noise per trial and task, the same draws for every method of a (problem, round)."""
    rng = np.random.default_rng([seed, problem.index, rnd])
    return rng.standard_normal((trials, problem.n_tasks)) * np.asarray(problem.noise_sd)


def round_seed(seed: int, problem: Problem, rnd: int) -> int:
    """The seed of the cocoa mission and of the Optuna sampler of a (problem, round)."""
    return (seed * 1_000_003 + problem.index * 1_009 + rnd) % (2**31 - 1)


# ----------------------------------------------------------------------------------------------
# The cocoa daemon over HTTP


class ApiError(RuntimeError):
    pass


class Daemon:
    """Starts `cocoa serve` on a free loopback port with a throw-away database; stops it."""

    def __init__(self, binary: Path):
        self.binary = binary
        self.dir = Path(tempfile.mkdtemp(prefix="cocoa-peers-"))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.log = open(self.dir / "daemon.log", "wb")
        env = dict(os.environ)
        env.setdefault("COCOA_LOG", "warn")
        self.proc = subprocess.Popen(
            [str(binary), "serve", "--addr", f"127.0.0.1:{self.port}",
             "--db", str(self.dir / "cocoa.db"), "--no-auth", "--no-factor-cache"],
            stdout=self.log, stderr=subprocess.STDOUT, env=env)
        self.conn: http.client.HTTPConnection | None = None
        deadline = time.monotonic() + 30
        while True:
            if self.proc.poll() is not None:
                raise SystemExit(f"cocoa serve exited with {self.proc.returncode}; its log:\n"
                                 + (self.dir / "daemon.log").read_text(errors="replace"))
            try:
                status, _ = self.request("GET", "/healthz")
                if status == 200:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise SystemExit("cocoa serve did not answer /healthz within 30 s")
            time.sleep(0.1)

    def request(self, method: str, path: str, body=None, retries: int = 5):
        data = None if body is None else json.dumps(body).encode()
        headers = {"content-type": "application/json"} if data is not None else {}
        for attempt in range(retries + 1):
            if self.conn is None:
                self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=150)
            try:
                self.conn.request(method, path, body=data, headers=headers)
                resp = self.conn.getresponse()
                raw = resp.read()
            except (OSError, http.client.HTTPException):
                self.conn.close()
                self.conn = None
                if attempt == retries:
                    raise
                time.sleep(0.2)
                continue
            if resp.status == 503 and attempt < retries:  # busy: honour Retry-After
                time.sleep(float(resp.getheader("retry-after", "1") or 1))
                continue
            payload = json.loads(raw) if raw else None
            return resp.status, payload
        raise AssertionError("unreachable")

    def call(self, method: str, path: str, body=None, ok=(200, 201)):
        status, payload = self.request(method, path, body)
        if status not in ok:
            raise ApiError(f"{method} {path}: {status} {json.dumps(payload)}")
        return payload

    def version(self) -> str:
        try:
            out = subprocess.run([str(self.binary), "--version"], capture_output=True, text=True,
                                 timeout=30)
            return out.stdout.strip()
        except Exception:  # noqa: BLE001
            return "unknown"

    def stop(self):
        if self.conn is not None:
            self.conn.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def run_cocoa(daemon: Daemon, problem: Problem, rnd: int, args, noise: np.ndarray):
    mission = daemon.call("POST", "/v1/missions", {
        "name": f"{problem.name}-round-{rnd}",
        "tasks": problem.tasks,
        "traits": problem.traits,
        "species": [{"name": s["name"], "count": s["count"], "traits": s["traits"]}
                    for s in problem.species],
        "strategy": "allocation-ucb",
        "horizon": args.trials,
        "seed": round_seed(args.seed, problem, rnd),
    }, ok=(201,))
    mid = mission["id"]
    for j in range(args.trials):
        t0 = time.perf_counter()
        trial = daemon.call("POST", f"/v1/missions/{mid}/trials", None, ok=(201,))
        dt = time.perf_counter() - t0
        allocation = [[int(x) for x in row] for row in trial["allocation"]]
        problem.check_feasible(allocation)
        # The daemon's trait aggregate must be ours (the same y = x_m Q).
        for m in range(problem.n_tasks):
            mine = problem.aggregate_row(allocation[m])
            theirs = trial["aggregate"][m]
            assert all(abs(a - b) <= 1e-9 * max(1.0, abs(a)) for a, b in zip(mine, theirs)), (
                problem.name, allocation, mine, theirs)
        expected = problem.expected_rewards(allocation)
        observed = [e + float(n) for e, n in zip(expected, noise[j])]
        daemon.call("POST", f"/v1/missions/{mid}/trials/{trial['number']}/observations",
                    {"rewards": observed}, ok=(200,))
        yield allocation, sum(expected), sum(observed), dt
    daemon.call("DELETE", f"/v1/missions/{mid}", None, ok=(200, 204))


# ----------------------------------------------------------------------------------------------
# Optuna


def robot_params(problem: Problem):
    """One categorical per robot: (name, species); choices 0..M-1 a task, M idle."""
    return [(f"s{s}_r{i}", s) for s in range(problem.n_species) for i in range(problem.counts[s])]


def run_optuna(method: str, problem: Problem, rnd: int, args, noise: np.ndarray):
    import optuna

    seed = round_seed(args.seed, problem, rnd)
    if method == "tpe":
        sampler = optuna.samplers.TPESampler(seed=seed)
    else:
        sampler = optuna.samplers.GPSampler(seed=seed)
    study = optuna.create_study(direction="maximize", sampler=sampler)
    params = robot_params(problem)
    choices = list(range(problem.n_tasks + 1))  # n_tasks = idle
    dists = {name: optuna.distributions.CategoricalDistribution(choices) for name, _ in params}
    for j in range(args.trials):
        t0 = time.perf_counter()
        trial = study.ask(fixed_distributions=dists)
        dt = time.perf_counter() - t0
        allocation = [[0] * problem.n_species for _ in range(problem.n_tasks)]
        for name, s in params:
            task = trial.params[name]
            if task < problem.n_tasks:
                allocation[task][s] += 1
        problem.check_feasible(allocation)
        expected = problem.expected_rewards(allocation)
        observed = [e + float(n) for e, n in zip(expected, noise[j])]
        study.tell(trial, sum(observed))
        yield allocation, sum(expected), sum(observed), dt


# ----------------------------------------------------------------------------------------------
# Summary and plots


def checkpoints(budget: int) -> list[int]:
    return sorted({t for t in (10, 50, 100, budget) if t <= budget})


def load_runs(path: Path) -> dict:
    runs: dict = {}
    if not path.exists():
        return runs
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["method"], row["problem"], int(row["round"]))
            runs.setdefault(key, {"family": row["family"], "budget": int(row["budget"]),
                                  "trials": []})
            runs[key]["trials"].append({
                "trial": int(row["trial"]), "expected_total": float(row["expected_total"]),
                "bur": float(row["bur"]), "cmr": float(row["cmr"]),
                "suggest_seconds": float(row["suggest_seconds"])})
    # Only complete runs count (an interrupted run is rerun).
    return {k: v for k, v in runs.items() if len(v["trials"]) == v["budget"]}


def aggregate(runs: dict, keys, budget: int) -> dict:
    keys = list(keys)
    out = {"runs": len(keys)}
    if not keys:
        return out
    for t in checkpoints(budget):
        out[f"BUR@{t}"] = float(np.mean([runs[k]["trials"][t - 1]["bur"] for k in keys]))
    for t in sorted({50, budget} & set(range(1, budget + 1))):
        out[f"CMR@{t}"] = float(np.mean([runs[k]["trials"][t - 1]["cmr"] for k in keys]))
    ts = [r["suggest_seconds"] for k in keys for r in runs[k]["trials"]]
    out["s_per_suggestion"] = float(np.mean(ts))
    t95 = []
    for k in keys:
        hit = next((r["trial"] for r in runs[k]["trials"] if r["bur"] >= 0.95), None)
        t95.append(budget if hit is None else hit)
    out["T95"] = float(np.mean(t95))
    out["T95_reached"] = sum(
        any(r["bur"] >= 0.95 for r in runs[k]["trials"]) for k in keys)
    return out


def summarise(runs: dict, budget: int, methods) -> dict:
    def block(method, restrict=None):
        keys = [k for k in runs if k[0] == method and (restrict is None or k[1:] in restrict)]
        per = {fam: aggregate(runs, [k for k in keys if runs[k]["family"] == fam], budget)
               for fam in FAMILIES}
        per["overall"] = aggregate(runs, keys, budget)
        return per

    present = [m for m in METHODS if any(k[0] == m for k in runs)]
    summary = {"all_runs": {m: block(m) for m in present}}
    # The (problem, round) pairs every method ran: a like-for-like comparison.
    common = None
    for m in present:
        pairs = {k[1:] for k in runs if k[0] == m}
        common = pairs if common is None else common & pairs
    common = common or set()
    summary["common_runs"] = {
        "pairs": len(common),
        "rounds": sorted({r for _, r in common}),
        "methods": {m: block(m, common) for m in present},
    }
    # Paired by (problem, round) (the same noise draws): allocation-ucb minus each peer.
    if "allocation-ucb" in present:
        paired = {}
        for peer in present:
            if peer == "allocation-ucb":
                continue
            both = ({k[1:] for k in runs if k[0] == "allocation-ucb"}
                    & {k[1:] for k in runs if k[0] == peer})
            paired[peer] = {}
            for fam in (*FAMILIES, "overall"):
                pairs = sorted(pr for pr in both if fam == "overall"
                               or runs[("allocation-ucb", *pr)]["family"] == fam)
                cell = {"pairs": len(pairs)}
                for t in sorted({50, budget} & set(range(1, budget + 1))):
                    d = np.array([runs[("allocation-ucb", *pr)]["trials"][t - 1]["bur"]
                                  - runs[(peer, *pr)]["trials"][t - 1]["bur"] for pr in pairs])
                    if not len(d):
                        continue
                    cell[f"BUR@{t}"] = {
                        "mean_difference": float(d.mean()),
                        "standard_error": float(d.std(ddof=1) / math.sqrt(len(d)))
                        if len(d) > 1 else None,
                        "ucb_ahead": int((d > 1e-12).sum()), "ucb_behind": int((d < -1e-12).sum()),
                        "tied": int((abs(d) <= 1e-12).sum())}
                paired[peer][fam] = cell
        summary["paired_allocation_ucb_minus"] = paired
    # Per problem, mean over its rounds.
    per_problem = {}
    for m in present:
        for name in sorted({k[1] for k in runs if k[0] == m}):
            keys = [k for k in runs if k[0] == m and k[1] == name]
            per_problem.setdefault(name, {"family": runs[keys[0]]["family"]})[m] = {
                "runs": len(keys),
                **{f"BUR@{t}": float(np.mean([runs[k]["trials"][t - 1]["bur"] for k in keys]))
                   for t in sorted({50, budget} & set(range(1, budget + 1)))}}
    summary["per_problem"] = per_problem
    return summary


def plot(runs: dict, budget: int, path: Path):
    import matplotlib
    matplotlib.use("svg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = "cocoa-peers"
    colours = {"allocation-ucb": "#1f77b4", "tpe": "#d62728", "gp": "#2ca02c"}
    labels = {"allocation-ucb": "cocoa allocation-ucb", "tpe": "Optuna TPE",
              "gp": "Optuna GPSampler"}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), sharey=True)
    x = np.arange(1, budget + 1)
    for ax, fam in zip(axes, FAMILIES):
        for m in METHODS:
            keys = [k for k in runs if k[0] == m and runs[k]["family"] == fam]
            if not keys:
                continue
            curves = np.array([[r["bur"] for r in runs[k]["trials"]] for k in keys])
            mean = curves.mean(axis=0)
            se = curves.std(axis=0, ddof=1) / math.sqrt(len(keys)) if len(keys) > 1 else 0 * mean
            rounds = len({k[2] for k in keys})
            ax.plot(x, mean, color=colours[m], lw=1.6,
                    label=f"{labels[m]} ({len(keys)} runs, {rounds} round{'s' * (rounds > 1)})")
            ax.fill_between(x, mean - se, mean + se, color=colours[m], alpha=0.15, lw=0)
        ax.set_title(f"{fam}: BUR / exhaustive optimum")
        ax.set_xlabel("trial")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right", fontsize=8)
    axes[0].set_ylabel("best expected total so far / optimum (mean ± s.e.)")
    fig.tight_layout()
    fig.savefig(path, format="svg", metadata={"Date": None})
    plt.close(fig)


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": cpu, "python": platform.python_version()}


def shown_path(p: Path) -> str:
    """A path for the committed files: repository-relative, else only its name."""
    try:
        return str(p.resolve().relative_to(REPO))
    except ValueError:
        return f"<outside the repository>/{p.name}"


# ----------------------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="Relative paths are taken from the repository root, wherever the script is run from.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--problems", default="data/heldout-problems.json", help="problem file")
    ap.add_argument("--rounds", type=int, default=3, help="rounds per problem and method")
    ap.add_argument("--trials", type=int, default=200, help="budget per problem and round")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated")
    ap.add_argument("--daemon", default="target/release/cocoa", help="the cocoa binary")
    ap.add_argument("--out", default="docs/results/peers", help="results folder")
    ap.add_argument("--only", default="", help="comma-separated problem names (empty: all)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the noise, missions and samplers")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch intra-op threads of the GP sampler")
    ap.add_argument("--fresh", action="store_true", help="discard the runs already in OUT")
    ap.add_argument("--redo", default="",
                    help="comma-separated methods whose runs in OUT are discarded and run again "
                         "(e.g. allocation-ucb after a change to cocoa; the peers' runs do not "
                         "depend on it)")
    ap.add_argument("--report", action="store_true",
                    help="run nothing: rewrite summary.json, bur.svg and the tables from OUT/runs.csv")
    args = ap.parse_args()

    os.chdir(REPO)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in METHODS:
            ap.error(f"--methods: unknown {m!r} (one of {', '.join(METHODS)})")
    if args.trials < 1 or args.rounds < 1:
        ap.error("--trials and --rounds must be positive")

    spec = json.load(open(args.problems))
    problems = [Problem(i, p) for i, p in enumerate(spec["problems"])]
    for p in problems:
        err = p.verify()
        print(f"ground truth ok: {p.name} ({p.family}) optimum {p.optimum:.6f}, |diff| {err:.1e}",
              flush=True)
    if args.only:
        wanted = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = set(wanted) - {p.name for p in problems}
        if unknown:
            ap.error(f"--only: no such problem {sorted(unknown)}")
        problems = [p for p in problems if p.name in wanted]

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs_csv = out / "runs.csv"
    if args.fresh and runs_csv.exists():
        runs_csv.unlink()
    runs = load_runs(runs_csv)
    redo = {m.strip() for m in args.redo.split(",") if m.strip()}
    if redo - set(METHODS):
        ap.error(f"--redo: unknown {sorted(redo - set(METHODS))} (one of {', '.join(METHODS)})")
    runs = {k: v for k, v in runs.items() if k[0] not in redo}
    budgets = {v["budget"] for v in runs.values()}
    if args.report:
        if len(budgets) != 1:
            raise SystemExit(f"{runs_csv}: no complete run, or runs of several budgets")
        (args.trials,) = budgets
        write_outputs(out, runs, args, None)
        return 0
    if budgets and budgets != {args.trials}:
        raise SystemExit(f"{runs_csv} holds runs with budget {sorted(budgets)}, not "
                         f"{args.trials}: use another --out or --fresh")
    if runs_csv.exists():  # drop incomplete runs' rows
        with open(runs_csv, newline="") as f:
            rows = [r for r in csv.DictReader(f)
                    if (r["method"], r["problem"], int(r["round"])) in runs]
        with open(runs_csv, "w", newline="") as f:
            w = csv.DictWriter(f, CSV_FIELDS)
            w.writeheader()
            w.writerows(rows)

    versions = {"numpy": np.__version__}
    if any(m in ("tpe", "gp") for m in methods):
        import optuna
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        versions["optuna"] = optuna.__version__
        if "gp" in methods:
            import scipy
            import torch
            torch.set_num_threads(args.torch_threads)
            versions["torch"] = torch.__version__
            versions["scipy"] = scipy.__version__

    pending = [(m, p.name, r) for r in range(args.rounds) for p in problems for m in methods
               if (m, p.name, r) not in runs]
    print(f"{len(pending)} runs to do ({len(runs)} complete runs already in {args.out})",
          flush=True)
    daemon = None
    if any(k[0] == "allocation-ucb" for k in pending):
        binary = Path(args.daemon)
        if not binary.exists():
            raise SystemExit(f"no cocoa binary at {args.daemon}: build it with "
                             "`cargo build --release --locked` or pass --daemon PATH")
        daemon = Daemon(binary)
        versions["cocoa"] = daemon.version()
        print(f"cocoa daemon up on 127.0.0.1:{daemon.port} ({versions['cocoa']})", flush=True)

    started = time.time()
    wall = {m: 0.0 for m in methods}
    new_file = not runs_csv.exists()
    try:
        with open(runs_csv, "a", newline="") as f:
            writer = csv.DictWriter(f, CSV_FIELDS)
            if new_file:
                writer.writeheader()
            for rnd in range(args.rounds):
                for p in problems:
                    noise = round_noise(p, args.seed, rnd, args.trials)
                    for m in methods:
                        key = (m, p.name, rnd)
                        if key in runs:
                            continue
                        t0 = time.perf_counter()
                        gen = (run_cocoa(daemon, p, rnd, args, noise) if m == "allocation-ucb"
                               else run_optuna(m, p, rnd, args, noise))
                        best, cmr, trials, rows = -math.inf, 0.0, [], []
                        for j, (alloc, exp_total, obs_total, dt) in enumerate(gen, start=1):
                            best = max(best, exp_total)
                            cmr += 1.0 - exp_total / p.optimum
                            bur = best / p.optimum
                            trials.append({"trial": j, "expected_total": exp_total, "bur": bur,
                                           "cmr": cmr, "suggest_seconds": dt})
                            rows.append({
                                "method": m, "problem": p.name, "family": p.family,
                                "round": rnd, "trial": j, "budget": args.trials,
                                "allocation": json.dumps(alloc, separators=(",", ":")),
                                "expected_total": repr(exp_total),
                                "observed_total": repr(obs_total), "bur": repr(bur),
                                "cmr": repr(cmr), "suggest_seconds": f"{dt:.6f}"})
                        writer.writerows(rows)
                        f.flush()
                        runs[key] = {"family": p.family, "budget": args.trials, "trials": trials}
                        elapsed = time.perf_counter() - t0
                        wall[m] += elapsed
                        at = {t: trials[t - 1]["bur"] for t in checkpoints(args.trials)}
                        shown = " ".join(f"BUR@{t} {v:.3f}" for t, v in at.items())
                        print(f"{m:>14} round {rnd} {p.name:<40} {shown} CMR {cmr:7.1f} "
                              f"{np.mean([t['suggest_seconds'] for t in trials]):.4f} s/suggestion "
                              f"{elapsed:7.1f} s", flush=True)
    finally:
        if daemon is not None:
            daemon.stop()

    argv = [shown_path(Path(a)) if os.path.isabs(a) else a for a in sys.argv[1:]]
    write_outputs(out, runs, args, {
        "argv": ["scripts/peers.py", *argv],
        "wall_seconds": round(time.time() - started, 1),
        "method_seconds": {m: round(s, 1) for m, s in wall.items()},
        "daemon": shown_path(Path(args.daemon)) if daemon is not None else None,
        "versions": versions, "machine": machine(),
    })
    print(f"done in {time.time() - started:.0f} s", flush=True)
    return 0


def write_outputs(out: Path, runs: dict, args, invocation: dict | None):
    """summary.json (the invocations so far kept, this one added), bur.svg, tables on stdout."""
    summary_path = out / "summary.json"
    previous = {}
    if summary_path.exists() and not args.fresh:
        try:
            previous = json.load(open(summary_path))
        except (OSError, ValueError):
            previous = {}
    invocations = previous.get("invocations", [])
    if invocation is not None:
        invocations.append(invocation)
    protocol = {
        "problems": args.problems, "budget": args.trials, "seed": args.seed,
        "bur": "best noise-free expected total among the first t trials / exhaustive_optimum.total",
        "cmr": "sum over the first t trials of (1 - expected_total / optimum)",
        "s_per_suggestion": "mean seconds of one suggestion (cocoa: HTTP ask round trip; "
                            "Optuna: study.ask with every parameter sampled)",
        "T95": "mean first trial with BUR >= 0.95 (a run that never does counts as the budget)",
        "noise": "N(0, noise_sd^2) per task, the same draws per (problem, round, trial) "
                 "for every method",
        "optuna_encoding": "one categorical per robot: its task, or idle",
    }
    if invocation is None and "protocol" in previous:
        protocol = previous["protocol"]
    summary = {"protocol": protocol, **summarise(runs, args.trials, METHODS),
               "invocations": invocations}
    with open(summary_path, "w") as f:
        json.dump(summary, f, indent=2)
        f.write("\n")
    plot(runs, args.trials, out / "bur.svg")
    print_table(summary)
    print(f"\nwrote runs.csv, summary.json, bur.svg in {args.out}", flush=True)


def print_table(summary: dict):
    """The summary as Markdown tables (rows: family x method), as docs/results/peers/README.md has them."""
    blocks = [("all runs", summary["all_runs"])]
    if summary["common_runs"]["methods"] != summary["all_runs"]:  # some method ran fewer rounds
        blocks.append((f"the (problem, round) pairs every method ran "
                       f"({summary['common_runs']['pairs']})", summary["common_runs"]["methods"]))
    for title, block in blocks:
        cols = None
        for fam in (*FAMILIES, "overall"):
            for m, per in block.items():
                a = per[fam]
                if not a["runs"]:
                    continue
                if cols is None:
                    cols = [k for k in a if k.startswith(("BUR", "CMR"))]
                    print(f"\n{title}\n")
                    print("| family | method | runs | " + " | ".join(cols)
                          + " | T95 (runs reaching) | s/suggestion |")
                    print("| --- " * (len(cols) + 5) + "|")
                cells = [f"{a[k]:.3f}" if k.startswith("BUR") else f"{a[k]:.1f}" for k in cols]
                print(f"| {fam} | {m} | {a['runs']} | " + " | ".join(cells)
                      + f" | {a['T95']:.1f} ({a['T95_reached']}/{a['runs']})"
                      + f" | {a['s_per_suggestion']:.4f} |")
    paired = summary.get("paired_allocation_ucb_minus", {})
    if paired:
        print("\nallocation-ucb minus peer, paired by (problem, round): mean difference of BUR "
              "± standard error (pairs where allocation-ucb is ahead / behind / tied)\n")
        ts = sorted({k for cells in paired.values() for c in cells.values() for k in c
                     if k.startswith("BUR@")}, key=lambda k: int(k[4:]))
        print("| family | peer | pairs | " + " | ".join(ts) + " |")
        print("| --- " * (len(ts) + 3) + "|")
        for fam in (*FAMILIES, "overall"):
            for peer, cells in paired.items():
                c = cells[fam]
                if not c["pairs"]:
                    continue
                shown = []
                for t in ts:
                    d = c[t]
                    se = "" if d["standard_error"] is None else f" ± {d['standard_error']:.3f}"
                    shown.append(f"{d['mean_difference']:+.3f}{se} "
                                 f"({d['ucb_ahead']}/{d['ucb_behind']}/{d['tied']})")
                print(f"| {fam} | {peer} | {c['pairs']} | " + " | ".join(shown) + " |")
    per_problem = summary.get("per_problem", {})
    if per_problem:
        methods = [m for m in METHODS if any(m in v for v in per_problem.values())]
        ts = sorted({k for v in per_problem.values() for m in methods if m in v
                     for k in v[m] if k.startswith("BUR@")}, key=lambda k: int(k[4:]))
        print("\nper problem, BUR mean over its rounds (" + ", ".join(ts) + ")\n")
        print("| problem | " + " | ".join(methods) + " |")
        print("| --- " * (len(methods) + 1) + "|")
        order = sorted(per_problem, key=lambda n: (
            FAMILIES.index(per_problem[n]["family"]),
            [int(w) if w.isdigit() else w for w in n.split("-")]))
        for name in order:
            v = per_problem[name]
            cells = [" / ".join(f"{v[m][t]:.3f}" for t in ts) if m in v else "" for m in methods]
            print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    sys.exit(main())
