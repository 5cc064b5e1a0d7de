"""Paper Fig. 6: how likely is a collision when the target sits on the LQG-Obstacle's boundary?

Setting (the paper §V): the planar robot (docs/method.md §6) beside the disc of
``scenarios/disc.yaml``, with estimate ``x̂(0) = (start, start_velocity)``. A target ``c`` is
chosen once, on the boundary of the initial LQG-Obstacle for ``p`` (the first point along the
guiding path that is inside, refined by bisection to ``BOUNDARY_TOLERANCE`` and taken just
outside), and the LQG controller drives towards it for the whole run, with synthetic motion and
sensing noise. A trial is in collision at ``t`` when its true position is inside the grown disc.

The closed loop is linear Gaussian (docs/method.md §1), so the augmented state ``y = (x, x̂)``
is sampled *exactly* at ``t_j = j Δ`` with the one-step transition of ``prediction.discrete_step``:
``y_{j+1} = F y_j + G c + e_j``, ``e_j ~ N(0, Q_Δ)``, from ``x(0) ~ N(x̂(0), P)``, ``x̂(0)`` given
(the prediction's ``Y(0) = diag(P, 0)``). Collisions are only looked for at the sample times,
so the cumulative probability is that of the 30 Hz samples (a lower bound of the continuous
one). The per-instant probability is also computed without sampling, as the Gaussian
probability of the disc (one-dimensional quadrature), an independent check of the sampler.

``compare_with_drake`` runs the full Drake closed loop (plant, noise sources, sensor, Kalman
filter, controller: the systems of ``lqgobs_drake.systems``, with a constant target in place of
the selector) and tests that its statistics agree with the exact sampler's.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from itertools import repeat
from pathlib import Path

import numpy as np
from scipy.special import ndtr, ndtri
from scipy.stats import binom
from tqdm.auto import tqdm

from ..core.geometry.exact import primitive_probability
from ..core.geometry.shapes import Disc
from ..core.model.prediction import DEFAULT_TIME_STEP, discrete_step
from ..core.obstacle.obstacle import LQGObstacle, validate_probability
from ..errors import ScenarioError
from ..robots import PlanarRobot
from ..scenario import Scenario, load_scenario
from .common import new_figure, save_figure_atomically, write_json_atomically

NAME = "collision-probability"
#: Simulated seconds: long enough to see the cumulative probability creep after arrival.
DEFAULT_DURATION = 10.0
#: Bisection tolerance (m) of the target on the LQG-Obstacle's boundary.
BOUNDARY_TOLERANCE = 1e-4
#: Spacing (m) of the scan along the guiding path that brackets the boundary.
SCAN_SPACING = 0.01
#: Trials per chunk of the exact sampler. Small on purpose: an (8, 8) @ (8, N) product with
#: N < 4096 stays below OpenBLAS's threading threshold (8·8·N < 262 144), and a multithreaded
#: product of this size is 5–20× slower when the 2 cores are shared with other work; the
#: (8, 2048) float64 state (128 kB) also stays in cache.
DEFAULT_CHUNK = 2048
#: Threads of the exact sampler (the machine this was written for has 2 cores).
DEFAULT_WORKERS = min(2, os.cpu_count() or 1)
#: Least number of Gauss–Legendre nodes of the disc-probability quadrature.
QUADRATURE_NODES = 128
#: Agreement tolerance of the Drake comparison, in standard errors (two-sided 4σ: a false
#: alarm probability of 6e-5 per statistic, < 3e-3 over the few dozen statistics compared).
Z_TOLERANCE = 4.0


# -- setting ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class DiscSetting:
    """The Fig. 6 setting: robot, closed loop, LQG-Obstacle, the grown disc (configuration
    space), the initial estimate ``x_hat0`` (4,), the boundary ``target`` (2,) m and its arc
    length along the guiding path (m)."""

    scenario: Scenario
    robot: PlanarRobot
    obstacle: LQGObstacle
    disc: Disc
    x_hat0: np.ndarray
    target: np.ndarray
    target_arc_length: float

    @property
    def loop(self):
        """The LQG closed loop (``linear.ClosedLoop``)."""
        return self.robot.closed_loop


def path_point(path_points: np.ndarray, s: float) -> np.ndarray:
    """The point (d,) at arc length ``s`` (m) along the polyline ``path_points`` (w, d),
    clamped to its ends."""
    pts = np.asarray(path_points, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, seg.size - 1))
    return pts[i] + (s - cum[i]) / seg[i] * (pts[i + 1] - pts[i])


def boundary_target(
    obstacle: LQGObstacle,
    x_hat0: np.ndarray,
    path_points: np.ndarray,
    *,
    spacing: float = SCAN_SPACING,
    tol: float = BOUNDARY_TOLERANCE,
) -> tuple[np.ndarray, float]:
    """The first point (d,) along the polyline ``path_points`` (w, d) where the LQG-Obstacle of
    ``x_hat0`` begins, bisected to ``tol`` m and returned on the free side, with its arc length.

    Raises ``ValueError`` if the path's start is inside or the whole path is free (then there is
    no boundary on it to choose).
    """
    pts = np.asarray(path_points, dtype=float)
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    s_grid = np.append(np.arange(0.0, length, spacing), length)
    inside = obstacle.contains(x_hat0, np.array([path_point(pts, s) for s in s_grid]))
    if inside[0]:
        raise ValueError("the guiding path starts inside the LQG-Obstacle")
    if not inside.any():
        raise ValueError("the guiding path never enters the LQG-Obstacle")
    k = int(np.argmax(inside))
    lo, hi = s_grid[k - 1], s_grid[k]
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if obstacle.contains(x_hat0, path_point(pts, mid))[0]:
            hi = mid
        else:
            lo = mid
    return path_point(pts, lo), float(lo)


def disc_setting(*, p: float = 0.01, bound: str = "ellipsoid", scenario="disc") -> DiscSetting:
    """Build the Fig. 6 setting for bound ``p`` and ``bound`` from a one-disc scenario."""
    scenario = load_scenario(scenario) if not isinstance(scenario, Scenario) else scenario
    discs = [o for o in scenario.obstacles if isinstance(o, Disc)]
    if len(discs) != 1 or len(scenario.obstacles) != 1:
        raise ScenarioError(f"{scenario.source}: the experiment needs exactly one disc obstacle")
    robot = scenario.robot_model()
    # The paper's setting: the boundary of the LQG-Obstacle on the tabulated grid (the figure
    # samples the same grid); the selector's test also covers the times in between.
    obstacle = LQGObstacle(
        robot, scenario.obstacles, p=validate_probability(p), bound=bound, between_samples=False
    )
    x_hat0 = np.concatenate([scenario.start, scenario.start_velocity])
    target, s = boundary_target(obstacle, x_hat0, scenario.path)
    return DiscSetting(scenario, robot, obstacle, obstacle.obstacles[0], x_hat0, target, s)


# -- analytic prediction ---------------------------------------------------------------------
def _psd_sqrt(mat: np.ndarray) -> np.ndarray:
    """A factor S with S Sᵀ = mat for a PSD ``mat`` (eigen-decomposition: Q_Δ may be
    singular to round-off, where Cholesky fails)."""
    w, U = np.linalg.eigh(0.5 * (mat + mat.T))
    return U * np.sqrt(np.maximum(w, 0.0))


def predicted_configuration(loop, x_hat0, target, num_steps: int, time_step: float):
    """Exact mean (J, d) and covariance (J, d, d) of the configuration at ``t_j = j Δ``,
    j = 0..num_steps, by the same recursion as the prediction tables but to any horizon."""
    F, G, Q = discrete_step(loop.A_aug, loop.B_aug, loop.M_aug, time_step)
    n = loop.model.num_states
    C_aug = loop.C_aug
    mean = np.concatenate([x_hat0, x_hat0])
    cov = np.zeros((2 * n, 2 * n))
    cov[:n, :n] = loop.P
    drift = G @ np.asarray(target, dtype=float)
    d = C_aug.shape[0]
    means = np.empty((num_steps + 1, d))
    covs = np.empty((num_steps + 1, d, d))
    for j in range(num_steps + 1):
        means[j] = C_aug @ mean
        covs[j] = C_aug @ cov @ C_aug.T
        mean = F @ mean + drift
        cov = F @ cov @ F.T + Q
    return means, 0.5 * (covs + np.swapaxes(covs, 1, 2))


@lru_cache(maxsize=8)
def _gauss_legendre(nodes: int):
    # Cached: leggauss solves a (nodes, nodes) eigenproblem, slow under a busy BLAS.
    return np.polynomial.legendre.leggauss(nodes)


def disc_probability(means, covs, center, radius: float, *, nodes: int | None = None):
    """P(|q − center| < radius) (J,) for q ~ N(means (J, 2), covs (J, 2, 2)).

    In the covariance's eigenframe ``u`` the coordinates are independent; conditioning on
    ``u₁ = radius cos θ`` leaves an interval of ``u₂``, so ``P = ∫₀^π φ₁(u₁) [Φ(b) − Φ(a)]
    radius sin θ dθ``, smooth in θ and integrated by Gauss–Legendre. Differences of Φ are
    taken on the tail that keeps relative accuracy for probabilities down to ~1e-300. The
    default ``nodes`` (``QUADRATURE_NODES``, more for a disc much wider than the Gaussian)
    gives ~1e-14 relative accuracy against the noncentral χ² of an isotropic Gaussian.
    """
    means = np.asarray(means, dtype=float)
    w, U = np.linalg.eigh(np.asarray(covs, dtype=float))
    s = np.sqrt(np.maximum(w, 1e-300))  # (J, 2)
    if nodes is None:
        # ~16 nodes per standard deviation along the half circle keep the peak resolved.
        nodes = int(min(4096, max(QUADRATURE_NODES, np.ceil(16 * radius / s.min()))))
    m = np.einsum("jba,jb->ja", U, means - np.asarray(center, dtype=float))  # (J, 2)
    x, wt = _gauss_legendre(int(nodes))
    theta = 0.5 * np.pi * (x + 1.0)
    wt = 0.5 * np.pi * wt
    u1 = radius * np.cos(theta)  # (K,)
    half = radius * np.sin(theta)
    z1 = (u1[None, :] - m[:, :1]) / s[:, :1]
    dens = np.exp(-0.5 * z1**2) / (np.sqrt(2 * np.pi) * s[:, :1])
    a = (-half[None, :] - m[:, 1:]) / s[:, 1:]
    b = (half[None, :] - m[:, 1:]) / s[:, 1:]
    # Φ(b) − Φ(a) = Φ(−a) − Φ(−b): use whichever side is the small tail.
    mass = np.where(a > 0, ndtr(-a) - ndtr(-b), ndtr(b) - ndtr(a))
    return np.sum(dens * mass * (radius * np.sin(theta) * wt)[None, :], axis=1)


def bound_risk(setting: DiscSetting, means, covs) -> np.ndarray:
    """The bound's own per-instant risk (J,) along the predicted means: ``1 − χ²₂(D²)`` for
    the ellipsoid bound, ``Φ(−D)`` for the half-space bound, with D the Mahalanobis
    distance to the disc, and ``min(Φ(−D), P̂)`` for the exact bound (``core.geometry.exact``'s upper
    bound of the disc's probability). Its maximum is p for a target on the boundary."""
    metric = np.linalg.inv(covs)
    w, U = np.linalg.eigh(0.5 * (metric + np.swapaxes(metric, 1, 2)))
    dist = setting.disc.mahalanobis_distance(means[:, None, :], (w, U))[:, 0]
    if setting.obstacle.bound == "ellipsoid":
        return np.exp(-0.5 * dist**2)  # the χ²₂ survival function
    if setting.obstacle.bound == "exact":
        cap = np.where(dist > 0, ndtr(-dist), 1.0)
        return primitive_probability(setting.disc, means, covs, cap=cap)
    return ndtr(-dist)


# -- exact sampler ---------------------------------------------------------------------------
@dataclass
class ExactSample:
    """Counts of the exact sampler at ``times`` (J,) s for each disc radius of ``radii`` (R,):
    ``inside`` (R, J) trials in the disc at t_j, ``ever`` (R, J) trials that have been in it at
    some t_i ≤ t_j; ``snapshots`` maps a step index j to the positions (trials, d) at t_j."""

    trials: int
    times: np.ndarray
    radii: np.ndarray
    inside: np.ndarray
    ever: np.ndarray
    snapshots: dict = field(default_factory=dict)
    seconds: float = 0.0


def _sample_chunk(size: int, rng: np.random.Generator, model: dict, progress_bar) -> tuple:
    """One chunk of ``sample_exact``: counts (R, J) inside / ever inside, and snapshots."""
    n, J = model["n"], model["J"]
    F, noise_factor, drift, C = model["F"], model["noise_factor"], model["drift"], model["C"]
    center, r2 = model["center"], model["r2"]
    R = r2.shape[0]
    inside = np.zeros((R, J), dtype=np.int64)
    ever = np.zeros((R, J), dtype=np.int64)
    snaps = {}
    y = np.empty((2 * n, size))
    y[:n] = model["x_hat0"][:, None] + model["p_factor"] @ rng.standard_normal((n, size))
    y[n:] = model["x_hat0"][:, None]
    noise = np.empty((2 * n, size))
    hit_before = np.zeros((R, size), dtype=bool)
    for j in range(J):
        pos = C @ y[:n]  # (d, size)
        offset = pos - center
        d2 = np.einsum("ak,ak->k", offset, offset)
        hit = d2[None, :] < r2  # (R, size)
        hit_before |= hit
        inside[:, j] = np.count_nonzero(hit, axis=1)
        ever[:, j] = np.count_nonzero(hit_before, axis=1)
        if j in model["snapshot_steps"]:
            snaps[j] = pos.T.copy()
        if j < J - 1:
            rng.standard_normal(out=noise)
            y = F @ y
            y += noise_factor @ noise
            y += drift
    progress_bar.update(1)
    return inside, ever, snaps


def sample_exact(
    loop,
    x_hat0,
    target,
    center,
    radii,
    *,
    trials: int,
    num_steps: int,
    time_step: float,
    rng: np.random.Generator,
    snapshot_steps=(),
    chunk: int = DEFAULT_CHUNK,
    workers: int | None = None,
    progress: bool = True,
) -> ExactSample:
    """Sample ``trials`` closed-loop runs exactly at ``t_j = j Δ`` (j = 0..num_steps) and count
    the positions inside discs of ``radii`` (R,) m about ``center`` (d,).

    The state is kept coordinate-major, (2n, trials): an (8, 8) @ (8, N) product is ~40× faster
    in OpenBLAS than the (N, 8) @ (8, 8) one. Trials run in chunks of ``chunk``, each with its
    own generator spawned from ``rng``, on ``workers`` threads (default: up to 2; numpy's
    sampling and products release the GIL). The sample depends on ``rng``'s seed and on
    ``chunk``, not on ``workers``.
    """
    start = time.perf_counter()
    F, G, Q = discrete_step(loop.A_aug, loop.B_aug, loop.M_aug, time_step)
    radii = np.atleast_1d(np.asarray(radii, dtype=float))
    model = {
        "n": loop.model.num_states,
        "J": num_steps + 1,
        "F": F,
        "noise_factor": _psd_sqrt(Q),
        "p_factor": _psd_sqrt(loop.P),
        "drift": (G @ np.asarray(target, dtype=float))[:, None],
        "C": loop.model.C,
        "x_hat0": np.asarray(x_hat0, dtype=float),
        "center": np.asarray(center, dtype=float)[:, None],
        "r2": (radii**2)[:, None],
        "snapshot_steps": frozenset(int(j) for j in snapshot_steps),
    }
    sizes = [min(chunk, trials - i) for i in range(0, trials, chunk)]
    generators = rng.spawn(len(sizes))
    workers = DEFAULT_WORKERS if workers is None else max(1, int(workers))
    bar = tqdm(
        total=len(sizes), desc="exact sampler", unit="chunk", disable=not progress, leave=False
    )
    with ThreadPoolExecutor(max_workers=workers) as pool:
        parts = list(pool.map(_sample_chunk, sizes, generators, repeat(model), repeat(bar)))
    bar.close()
    snapshots = {
        j: np.concatenate([part[2][j] for part in parts]) for j in sorted(model["snapshot_steps"])
    }
    return ExactSample(
        trials=int(trials),
        times=np.arange(num_steps + 1) * time_step,
        radii=radii,
        inside=sum(part[0] for part in parts),
        ever=sum(part[1] for part in parts),
        snapshots=snapshots,
        seconds=time.perf_counter() - start,
    )


# -- the experiment --------------------------------------------------------------------------
def _num_steps(duration: float, time_step: float) -> int:
    if not (np.isfinite(duration) and duration > 0 and np.isfinite(time_step) and time_step > 0):
        raise ValueError(f"duration and time_step must be positive, got {duration}, {time_step}")
    return int(round(duration / time_step))


def run_collision_probability(
    *,
    trials: int = 100_000,
    p: float = 0.01,
    bound: str = "ellipsoid",
    seed: int = 0,
    duration: float = DEFAULT_DURATION,
    time_step: float = DEFAULT_TIME_STEP,
    progress: bool = True,
    chunk: int = DEFAULT_CHUNK,
    scenario="disc",
) -> dict:
    """Run the Fig. 6 experiment with ``trials`` exact samples; returns the result dict.

    Scalars (JSON): ``p``, ``bound``, ``trials``, ``seed``, ``duration_s``, ``time_step_s``,
    ``target`` (m), ``max_instant_probability`` (over the sample times) and its time and
    standard error, ``cumulative_probability`` (at the end), ``ratio_below_p`` = p / max
    instant (None if no trial collided), the analytic per-instant maximum, ``max_bound_risk``
    (the bound's own risk along the mean: p, up to the bisection tolerance), the largest
    z-score of the sampled against the analytic per-instant probability, ``seconds`` (wall
    time, setup included) and ``sampler_seconds``. ``series`` holds the arrays (J,): times (s),
    instant, cumulative, analytic and bound risk.
    """
    wall = time.perf_counter()
    trials = int(trials)
    if trials <= 0:
        raise ValueError(f"trials must be positive, got {trials}")
    setting = disc_setting(p=p, bound=bound, scenario=scenario)
    num_steps = _num_steps(duration, time_step)
    rng = np.random.default_rng(seed)
    sample = sample_exact(
        setting.loop,
        setting.x_hat0,
        setting.target,
        setting.disc.center,
        [setting.disc.radius],
        trials=trials,
        num_steps=num_steps,
        time_step=time_step,
        rng=rng,
        chunk=chunk,
        progress=progress,
    )
    means, covs = predicted_configuration(
        setting.loop, setting.x_hat0, setting.target, num_steps, time_step
    )
    analytic = disc_probability(means, covs, setting.disc.center, setting.disc.radius)
    risk = bound_risk(setting, means, covs)
    return _experiment_result(
        setting, sample, analytic, risk, bound=bound, trials=trials, seed=seed,
        num_steps=num_steps, time_step=time_step, wall=wall,
    )  # fmt: skip


def _experiment_result(
    setting, sample, analytic, risk, *, bound, trials, seed, num_steps, time_step, wall
) -> dict:
    """The result dict of ``run_collision_probability`` (its docstring) from the exact
    ``sample`` of ``trials`` over ``num_steps`` steps of ``time_step`` (s), the ``analytic``
    per-instant probability and the bound's ``risk`` along the mean (arrays (J,)); ``wall``:
    the experiment's start on ``time.perf_counter`` (s)."""
    instant = sample.inside[0] / trials
    cumulative = sample.ever[0] / trials
    j_max = int(np.argmax(instant))
    p_max = float(instant[j_max])
    # Exact binomial z-scores against the analytic probability where ≥ 1 hit is expected.
    ok = np.flatnonzero(analytic * trials >= 1)
    z = np.array([binomial_z(int(sample.inside[0, j]), trials, analytic[j]) for j in ok])
    ja = int(np.argmax(analytic))
    result = {
        "experiment": NAME,
        "p": setting.obstacle.p,
        "bound": bound,
        "trials": trials,
        "seed": int(seed),
        "duration_s": num_steps * time_step,
        "time_step_s": float(time_step),
        "target": setting.target.tolist(),
        "target_arc_length_m": setting.target_arc_length,
        "x_hat0": setting.x_hat0.tolist(),
        "disc": {"center": setting.disc.center.tolist(), "radius": setting.disc.radius},
        "max_instant_probability": p_max,
        "max_instant_time_s": float(sample.times[j_max]),
        "max_instant_stderr": float(np.sqrt(p_max * (1 - p_max) / trials)),
        "cumulative_probability": float(cumulative[-1]),
        "cumulative_stderr": float(np.sqrt(cumulative[-1] * (1 - cumulative[-1]) / trials)),
        "ratio_below_p": (setting.obstacle.p / p_max) if p_max > 0 else None,
        "analytic_max_instant_probability": float(analytic[ja]),
        "analytic_max_time_s": float(sample.times[ja]),
        "analytic_ratio_below_p": float(setting.obstacle.p / analytic[ja]),
        "max_bound_risk": float(np.max(risk)),
        "max_abs_z_vs_analytic": float(np.max(np.abs(z))) if z.size else 0.0,
        "z_vs_analytic_times": int(z.size),
        "sampler_seconds": sample.seconds,
        "seconds": time.perf_counter() - wall,
        "series": {
            "times": sample.times,
            "instant": instant,
            "cumulative": cumulative,
            "analytic": analytic,
            "bound_risk": risk,
        },
    }
    return result


def plot_collision_probability(result: dict, path) -> Path:
    """Write the Fig. 6 plot (PNG): per-instant and cumulative collision probability against
    time, the analytic per-instant probability, the bound's risk along the mean, and p."""
    series = result["series"]
    t = np.asarray(series["times"])
    fig = new_figure(figsize=(7.0, 4.4), layout="constrained")
    ax = fig.add_subplot()
    floor = 0.5 / result["trials"]  # log axis: zero counts are drawn at half a trial
    curves = (
        ("cumulative", floor, {"color": "C3", "lw": 1.8}, "cumulative (sampled)"),
        ("instant", floor, {"color": "C0", "lw": 1.4}, "at each instant (sampled)"),
        ("analytic", 1e-12, {"color": "k", "lw": 0.9, "ls": "--"}, "at each instant (exact)"),
        ("bound_risk", 1e-12, {"color": "C2", "lw": 0.9, "ls": ":"}, "bound along the mean"),
    )
    for key, lowest, style, label in curves:
        ax.semilogy(t, np.maximum(series[key], lowest), label=label, **style)
    ax.axhline(result["p"], color="C1", lw=1.2, label=f"p = {result['p']:g}")
    ax.set_ylim(floor * 0.8, 1.0)
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("probability of collision")
    ratio = result["ratio_below_p"]
    ratio_text = f", {ratio:.2g}× below p" if ratio else ""
    ax.set_title(
        f"Target on the p = {result['p']:g} LQG-Obstacle ({result['bound']}), "
        f"{result['trials']:,} trials: max {result['max_instant_probability']:.2g}{ratio_text}",
        fontsize=9,
    )
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(loc="upper right", fontsize=8)
    return save_figure_atomically(fig, path)


def collision_probability_experiment(
    out_dir,
    *,
    trials: int = 100_000,
    bound: str = "ellipsoid",
    seed: int = 0,
    progress: bool = True,
    scenario="disc",
) -> tuple[Path, Path]:
    """Run the experiment and write ``out_dir/collision-probability.{json,png}`` atomically;
    returns ``(json_path, png_path)``. The JSON holds the scalars (not the series)."""
    out_dir = Path(out_dir)
    result = run_collision_probability(
        trials=trials, bound=bound, seed=seed, progress=progress, scenario=scenario
    )
    png = plot_collision_probability(result, out_dir / f"{NAME}.png")
    summary = {k: v for k, v in result.items() if k != "series"}
    js = write_json_atomically(out_dir / f"{NAME}.json", summary)
    return js, png


# -- validation against the full Drake diagram -----------------------------------------------
def build_fixed_target_diagram(setting: DiscSetting, *, time_step: float):
    """The scenario's diagram (``diagram.build_diagram``) with the selector replaced by the
    setting's constant boundary target, started at ``setting.x_hat0``, and ``state_log``
    sampling the plant state every ``time_step`` s. Returns the diagram."""
    from ..diagram import build_diagram

    d = setting.scenario.dim
    scenario = setting.scenario.with_overrides(
        start=setting.x_hat0[:d], start_velocity=setting.x_hat0[d:]
    )
    diagram, _ = build_diagram(
        scenario, robot=setting.robot, fixed_target=setting.target, log_period=time_step
    )
    return diagram


def drake_positions(
    setting: DiscSetting,
    *,
    runs: int,
    duration: float,
    time_step: float = DEFAULT_TIME_STEP,
    seed: int = 0,
    progress: bool = True,
) -> np.ndarray:
    """Positions (runs, J, d) at ``t_j = j Δ`` of ``runs`` simulations of the fixed-target
    Drake diagram. One Simulator is reused (SetTime(0), SetDefaultContext, SetRandomContext
    with a per-run seed from ``SeedSequence(seed)``), and the true initial state is drawn
    ``x(0) ~ N(x̂(0), P)`` from ``default_rng(seed)`` as the prediction assumes."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import Simulator

    num_steps = _num_steps(duration, time_step)
    diagram = build_fixed_target_diagram(setting, time_step=time_step)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    logger = diagram.GetSubsystemByName("state_log")
    rng = np.random.default_rng(seed)
    seeds = np.random.SeedSequence(seed).generate_state(runs)
    p_factor = _psd_sqrt(setting.loop.P)
    n = setting.loop.model.num_states
    C = setting.loop.model.C
    out = np.full((runs, num_steps + 1, C.shape[0]), np.nan)
    for r in tqdm(range(runs), desc="drake runs", unit="run", disable=not progress, leave=False):
        context.SetTime(0.0)
        diagram.SetDefaultContext(context)
        diagram.SetRandomContext(context, RandomGenerator(int(seeds[r])))
        x0 = setting.x_hat0 + p_factor @ rng.standard_normal(n)
        plant.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
        logger.FindMutableLog(context).Clear()
        simulator.Initialize()
        # Half a step past the end, so that the last periodic sample is taken.
        simulator.AdvanceTo(num_steps * time_step + 0.5 * time_step)
        log = logger.FindLog(context)
        idx = np.rint(log.sample_times() / time_step).astype(int)
        keep = idx <= num_steps
        out[r, idx[keep]] = (C @ log.data()[:, keep]).T
    if np.isnan(out).any():
        raise RuntimeError("the Drake log missed some sample times")
    return out


def radius_for_peak_probability(means, covs, center, target_probability: float) -> float:
    """The disc radius (m) about ``center`` whose exact per-instant probability peaks at
    ``target_probability`` along the Gaussians (means (J, 2), covs (J, 2, 2)), by bisection."""
    nearest = float(np.min(np.linalg.norm(means - center, axis=1)))
    lo, hi = 1e-6, nearest + 10.0 * float(np.sqrt(np.max(covs[:, 0, 0] + covs[:, 1, 1])))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.max(disc_probability(means, covs, center, mid)) < target_probability:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _proportion_z(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """z-score of k1/n1 against k2/n2 (sample 2 the larger) and the pooled standard error.

    The z-score comes from the exact binomial test of k1 ~ Bin(n1, pooled proportion), scaled
    by (1 + n1/n2)^-½ for the second sample's own error: the normal approximation would
    overstate the upper tail of the few-hit counts of the real disc."""
    pooled = (k1 + k2) / (n1 + n2)
    se = float(np.sqrt(pooled * (1 - pooled) * (1 / n1 + 1 / n2)))
    return binomial_z(k1, n1, pooled) / np.sqrt(1 + n1 / n2), se


def binomial_z(k: int, n: int, prob: float) -> float:
    """Signed z-score of ``k`` hits in ``n`` trials under Bin(n, prob): the normal quantile of
    the exact two-sided p-value, positive when k is above the mean n·prob."""
    if prob <= 0 or prob >= 1:
        return 0.0 if k == round(n * prob) else float(np.copysign(np.inf, k - n * prob))
    lower, upper = binom.cdf(k, n, prob), binom.sf(k - 1, n, prob)
    pval = min(1.0, 2.0 * min(lower, upper))
    return float(np.copysign(-ndtri(0.5 * pval), k - n * prob)) if pval < 1 else 0.0


def _std_and_se(values: np.ndarray) -> tuple[float, float]:
    """Sample std and its large-sample standard error sqrt((m₄ − s⁴)/n) / (2 s)."""
    centred = values - values.mean()
    var = float(np.mean(centred**2))
    m4 = float(np.mean(centred**4))
    return float(np.sqrt(var)), float(
        np.sqrt(max(m4 - var**2, 0.0) / values.size) / (2 * np.sqrt(var))
    )


def _probability_rows(exact, pos, center, radii, steps, exact_trials: int, time_step: float):
    """``compare_with_drake``'s rows of the per-instant and cumulative probabilities of each
    disc of ``radii`` (m) about ``center``, at the table steps ``steps``: the exact sampler's
    counts ``exact`` against the Drake runs' positions ``pos`` (runs, J, d)."""
    d2 = np.sum((pos - center) ** 2, axis=-1)  # (runs, J)
    runs = pos.shape[0]
    rows = []
    for r_i, rad in enumerate(radii):
        hit = d2 < rad**2
        ever = np.logical_or.accumulate(hit, axis=1)
        for j in steps:
            for name, k_exact, k_drake in (
                ("instant_probability", exact.inside[r_i, j], int(hit[:, j].sum())),
                ("cumulative_probability", exact.ever[r_i, j], int(ever[:, j].sum())),
            ):
                z, se = _proportion_z(int(k_drake), runs, int(k_exact), exact_trials)
                rows.append(
                    {
                        "statistic": name,
                        "radius_m": float(rad),
                        "time_s": j * time_step,
                        "exact": k_exact / exact_trials,
                        "drake": k_drake / runs,
                        "stderr": se,
                        "z": z,
                    }
                )
    return rows


def _distance_rows(disc, exact, pos, steps, time_step: float):
    """``compare_with_drake``'s rows of the mean and standard deviation of the signed distance
    to ``disc`` at the table steps ``steps``: the exact sampler's snapshots against the Drake
    runs' positions ``pos`` (runs, J, d)."""
    rows = []
    for j in steps:
        sd_exact = disc.signed_distance(exact.snapshots[j])
        sd_drake = disc.signed_distance(pos[:, j])
        se_mean = np.sqrt(sd_exact.var() / sd_exact.size + sd_drake.var() / sd_drake.size)
        rows.append(
            {
                "statistic": "signed_distance_mean",
                "radius_m": float(disc.radius),
                "time_s": j * time_step,
                "exact": float(sd_exact.mean()),
                "drake": float(sd_drake.mean()),
                "stderr": float(se_mean),
                "z": float((sd_drake.mean() - sd_exact.mean()) / se_mean),
            }
        )
        (s_e, se_e), (s_d, se_d) = _std_and_se(sd_exact), _std_and_se(sd_drake)
        se_std = float(np.hypot(se_e, se_d))
        rows.append(
            {
                "statistic": "signed_distance_std",
                "radius_m": float(disc.radius),
                "time_s": j * time_step,
                "exact": s_e,
                "drake": s_d,
                "stderr": se_std,
                "z": (s_d - s_e) / se_std,
            }
        )
    return rows


def _check_steps(check_times, analytic, duration: float, num_steps: int, time_step: float):
    """The sorted distinct step indices (at most ``num_steps``) nearest the ``check_times``
    (s) of ``compare_with_drake``; None: a third, two thirds and all of ``duration`` (s), and
    the time of the maximum of ``analytic`` (J,)."""
    if check_times is None:
        check_times = [
            duration / 3,
            2 * duration / 3,
            duration,
            float(np.argmax(analytic)) * time_step,
        ]
    return sorted({min(num_steps, int(round(t / time_step))) for t in check_times})


def compare_with_drake(
    *,
    runs: int = 1000,
    exact_trials: int = 100_000,
    p: float = 0.01,
    bound: str = "ellipsoid",
    seed: int = 0,
    duration: float = 3.0,
    time_step: float = DEFAULT_TIME_STEP,
    check_times=None,
    peak_probabilities=(0.05, 0.25),
    progress: bool = True,
) -> dict:
    """Test the exact sampler against ``runs`` simulations of the full Drake closed loop.

    At the ``check_times`` (s; default a third, two thirds and all of ``duration``, and the
    time of the exact per-instant maximum) both are compared on: the mean and standard deviation
    of the signed distance to the disc, and the per-instant and cumulative probability of the
    disc itself and of larger discs about the same centre, grown until their exact per-instant
    probability peaks at ``peak_probabilities`` (so that ~1,000 runs see enough hits).
    Each statistic gets a z-score with both samples' standard errors (probabilities: the exact
    binomial test against the pooled proportion, see ``_proportion_z``); the comparison passes
    when every |z| ≤ ``Z_TOLERANCE``. The Drake noise is white noise approximated by Gaussian
    samples held for h = ``NOISE_SAMPLE_PERIOD`` (5 ms): the covariance it adds over a step
    matches the white noise's to first order in h, leaving a relative error ~(h‖Ã‖)² ~ 2e-4,
    far below the statistical error of 1,000 runs.
    Returns a dict with ``rows`` (statistic, radius_m, time_s, exact, drake, stderr, z),
    ``max_abs_z``, ``passed``, run counts and wall times.
    """
    setting = disc_setting(p=p, bound=bound)
    num_steps = _num_steps(duration, time_step)
    means, covs = predicted_configuration(
        setting.loop, setting.x_hat0, setting.target, num_steps, time_step
    )
    center, radius = setting.disc.center, setting.disc.radius
    analytic = disc_probability(means, covs, center, radius)
    steps = _check_steps(check_times, analytic, duration, num_steps, time_step)
    radii = [radius] + [
        radius_for_peak_probability(means, covs, center, q) for q in peak_probabilities
    ]
    exact = sample_exact(
        setting.loop,
        setting.x_hat0,
        setting.target,
        center,
        radii,
        trials=exact_trials,
        num_steps=num_steps,
        time_step=time_step,
        rng=np.random.default_rng(np.random.SeedSequence([seed, 1])),
        snapshot_steps=steps,
        progress=progress,
    )
    start = time.perf_counter()
    pos = drake_positions(
        setting, runs=runs, duration=duration, time_step=time_step, seed=seed, progress=progress
    )
    drake_seconds = time.perf_counter() - start
    rows = _probability_rows(exact, pos, center, radii, steps, exact_trials, time_step)
    rows += _distance_rows(setting.disc, exact, pos, steps, time_step)
    max_abs_z = max(abs(r["z"]) for r in rows)
    return {
        "p": setting.obstacle.p,
        "bound": bound,
        "runs": int(runs),
        "exact_trials": int(exact_trials),
        "duration_s": num_steps * time_step,
        "time_step_s": float(time_step),
        "check_times_s": [j * time_step for j in steps],
        "radii_m": [float(r) for r in radii],
        "tolerance_z": Z_TOLERANCE,
        "max_abs_z": float(max_abs_z),
        "passed": bool(max_abs_z <= Z_TOLERANCE),
        "drake_seconds": drake_seconds,
        "drake_seconds_per_run": drake_seconds / runs,
        "exact_seconds": exact.seconds,
        "rows": rows,
    }
