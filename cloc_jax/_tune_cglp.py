"""Gradient tuning of a CgLp with shaped reset so that its DF approximates ``s^(j beta)``.

The element is the paper's Fig. 3b without the tamed differentiator: FORE
``1/(s/omega_r + 1)`` (state times ``gamma`` at resets) whose reset signal is
``SF(s) = Q(s) K(s)``, ``K = 1/(s/omega_r + 1)``, ``Q`` the recursive filter of eq. (Q) with
``omega_z1 = omega_p1 = omega_l`` and ratios ``zeta``, ``eta``; followed by the lead
``(s/(kappa omega_r) + 1)/(s/omega_f + 1)`` (eq. (fore)). The paper's design step 5 asks for
``zeta`` and ``eta`` "through optimization" without a method; this module is that method.

Loss (all on ``n_points`` log-spaced frequencies over ``[omega_l, omega_h]``):

- phase: ``mean((p_i - beta ln(10) x_i - c)^2)`` in deg^2, ``p`` the DF phase, ``x = log10
  omega``, with the offset ``c`` free (eliminated in closed form: the mean residual);
- gain: ``mean((g_i - mean g)^2)`` in dB^2 (flatness; ``gain_db=`` also pulls the mean to
  a level);
- harmonics: ``mean((|H_3| / |H_1|)^2)`` in %^2 on ``harmonic_points`` log-spaced
  frequencies over ``[omega_l/10, omega_l]`` -- the paper's first requirement on ``SF``
  (low higher-harmonic content below the band, Section IV).

Constraints by reparametrization (the optimizer works on unconstrained ``u``):
``zeta = zeta_min + (zeta_max - zeta_min) sigmoid(u)`` (``eta`` alike), ``gamma = tanh u``,
``omega_r = omega_l e^u``, ``kappa = e^u``, ``omega_f = omega_h e^u``. ``zeta_min =
max(1, (omega_h/omega_l)^(1/(M-1)))`` (and ``eta_min`` with ``N``) keeps design step 6,
``omega_zM >= omega_h`` and ``omega_pN >= omega_h``, true at every step; ``zeta_max =
(max_corner/omega_l)^(1/(M-1))`` keeps every corner of ``Q`` below ``max_corner`` (default
``1e6 omega_h``). Without that cap the loss drifts to ``eta -> inf`` (the poles beyond the
first leave the band), and realisations with corners near 1e20 rad/s lose all precision
(state-space frequency responses and simulations alike).

``M`` and ``N`` are static shapes. Given, they are used as is; not given, they are chosen
once by step 6 from the start point (``M = 1 + ceil(log(omega_h/omega_l)/log zeta0)``,
likewise ``N`` with ``eta0``, then ``N = max(N, M)`` so that ``Q`` is proper) and held while
zeta and eta move; the reparametrization above then keeps step 6 satisfied.

The DF used in the loss is the closed form of :mod:`cloc_jax._hosidf` specialised to the
scalar FORE (``A = -omega_r``, ``B = omega_r``, ``C = 1``, ``A_rho = gamma``):

    P1 = omega_r / (j omega + omega_r),   E = exp(-omega_r pi / omega),
    z0 = -(1 - gamma) Im(P1 e^{-j phi}) / (1 + gamma E),
    H_n = 2j (omega/pi) e^{j n phi} (1 + E) z0 / (j n omega + omega_r) + [n = 1] P1,

with ``phi = angle SF(j omega) = sum atan(omega/omega_zm) - sum atan(omega/omega_pn) -
atan(omega/omega_r)``; the CgLp's n-th HOSIDF is ``H_n D(j n omega)``. It is elementwise
(fast to compile); tests check it against :func:`cloc_jax.cglp_hosidf` and the exact steady
state, and :class:`TuneResult` metrics are recomputed through the library's blocks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from ._cglp import CgLp, cglp, default_kappa
from ._shaping_filter import shaping_filter
from ._tune_engine import EngineState
from ._tune_metrics import N_METRIC_POINTS, DFMetrics, check_band, check_beta, df_metrics, metric_grid
from ._tune_session import TuneInterrupted, TuningSession, check_real, check_run_settings
from ._validate import check_finite, check_int, check_positive, check_range, require_x64

__all__ = [
    "DEFAULT_WEIGHTS",
    "PARAM_NAMES",
    "TuneInterrupted",
    "TuneResult",
    "cglp_df",
    "cglp_loss",
    "cglp_session",
    "step6_orders",
    "tune_cglp",
]

# the CgLp tuner's parameters, in the order of u, of TuneResult.params and of cloc-jax tune's options
PARAM_NAMES = ("zeta", "eta", "gamma", "omega_r", "kappa", "omega_f")
DEFAULT_FREE = ("zeta", "eta", "gamma", "omega_r", "kappa")
DEFAULT_WEIGHTS = {"phase": 1.0, "gain": 3.0, "harmonics": 0.01, "level": 0.0}
_SPREAD = np.array([0.5, 0.5, 0.5, 0.5, 0.3, 0.5])  # start perturbation in u, per parameter


# ----------------------------------------------------------------------------- the DF
def cglp_df(omega, zeta, eta, gamma, omega_r, kappa, omega_f, *, omega_l, M: int, N: int, n: int = 1, xp=jnp):
    """n-th HOSIDF of the shaped-reset CgLp (closed form in the module docstring); jittable.
    ``xp=numpy`` evaluates it in plain numpy (no tracing; for plots)."""
    w = xp.asarray(omega, dtype=xp.float64)
    wz = omega_l * zeta ** xp.arange(M)  # eq. (Q): omega_z(m+1) = zeta omega_zm
    wp = omega_l * eta ** xp.arange(N)  # eq. (Q): omega_p(i+1) = eta omega_pi
    phi = (xp.sum(xp.arctan(w[..., None] / wz), -1) - xp.sum(xp.arctan(w[..., None] / wp), -1)
           - xp.arctan(w / omega_r))  # eq. (varphi_sf): phi = angle Q K
    P1 = omega_r / (1j * w + omega_r)
    E = xp.exp(-omega_r * xp.pi / w)
    z0 = -(1.0 - gamma) * xp.imag(P1 * xp.exp(-1j * phi)) / (1.0 + gamma * E)
    h = 2j * (w / xp.pi) * xp.exp(1j * n * phi) * (1.0 + E) * z0 / (1j * n * w + omega_r)
    if n == 1:
        h = h + P1
    lead = (1.0 + 1j * n * w / (kappa * omega_r)) / (1.0 + 1j * n * w / omega_f)  # eq. (fore): D(j n omega)
    return h * lead


def step6_orders(omega_l, omega_h, zeta, eta) -> tuple[int, int]:
    """Design step 6: smallest ``M``, ``N`` with ``omega_l zeta^(M-1) >= omega_h`` and
    ``omega_l eta^(N-1) >= omega_h``, then ``N = max(N, M)`` (``Q`` proper)."""
    r = math.log(omega_h / omega_l)
    M = 1 + max(1, math.ceil(r / math.log(zeta) - 1e-12))
    N = 1 + max(1, math.ceil(r / math.log(eta) - 1e-12))
    return M, max(N, M)


def _ratio_min(omega_l, omega_h, order):
    return max(1.0, (omega_h / omega_l) ** (1.0 / (order - 1)))


# ----------------------------------------------------------------------------- problem
@dataclasses.dataclass(frozen=True)
class _Problem:
    omega_l: float
    omega_h: float
    beta: float
    M: int
    N: int
    weights: tuple  # (phase, gain, harmonics, level)
    gain_db: float
    n_points: int
    harmonic_points: int
    max_corner: float

    @property
    def zeta_min(self):
        return _ratio_min(self.omega_l, self.omega_h, self.M)

    @property
    def eta_min(self):
        return _ratio_min(self.omega_l, self.omega_h, self.N)

    @property
    def zeta_max(self):
        return (self.max_corner / self.omega_l) ** (1.0 / (self.M - 1))

    @property
    def eta_max(self):
        return (self.max_corner / self.omega_l) ** (1.0 / (self.N - 1))

    def to_params(self, u, xp=jnp):
        """Unconstrained u (6,) -> (zeta, eta, gamma, omega_r, kappa, omega_f)."""
        sig = lambda v: 1.0 / (1.0 + xp.exp(-v))
        zeta = self.zeta_min + (self.zeta_max - self.zeta_min) * sig(u[0])
        eta = self.eta_min + (self.eta_max - self.eta_min) * sig(u[1])
        return (zeta, eta, xp.tanh(u[2]), self.omega_l * xp.exp(u[3]), xp.exp(u[4]), self.omega_h * xp.exp(u[5]))

    def to_u(self, p: Mapping) -> np.ndarray:
        def logit(x, lo, hi):
            t = (x - lo) / (hi - lo)
            return math.log(t / (1.0 - t))

        return np.array([logit(p["zeta"], self.zeta_min, self.zeta_max), logit(p["eta"], self.eta_min, self.eta_max),
                         math.atanh(p["gamma"]), math.log(p["omega_r"] / self.omega_l), math.log(p["kappa"]),
                         math.log(p["omega_f"] / self.omega_h)])

    def loss_terms(self, u, xp=jnp):
        """The loss terms at ``u`` (``xp=numpy``: evaluated in plain numpy, no tracing)."""
        return self.terms_at(*self.to_params(u, xp), xp=xp)

    def terms_at(self, zeta, eta, gamma, wr, kappa, wf, *, omega_l=None, xp=jnp):
        """The loss terms at given parameters (``omega_l``: Q's first corner, default the band's low end)."""
        w = metric_grid(self.omega_l, self.omega_h, self.n_points)
        df = dict(omega_l=self.omega_l if omega_l is None else omega_l, M=self.M, N=self.N, xp=xp)
        h = cglp_df(w, zeta, eta, gamma, wr, kappa, wf, **df)
        p = xp.unwrap(xp.angle(h))
        r = p - self.beta * np.log(10.0) * np.log10(w)  # eq. (complex_phase): slope beta ln 10 per decade
        r = xp.degrees(r - xp.mean(r))  # free offset: the least-squares c is the mean residual
        g = 20.0 * xp.log10(xp.abs(h))
        wlow = np.logspace(np.log10(self.omega_l) - 1.0, np.log10(self.omega_l), self.harmonic_points)
        h1 = cglp_df(wlow, zeta, eta, gamma, wr, kappa, wf, n=1, **df)
        h3 = cglp_df(wlow, zeta, eta, gamma, wr, kappa, wf, n=3, **df)
        return {
            "phase": xp.mean(r**2),
            "gain": xp.mean((g - xp.mean(g)) ** 2),
            "harmonics": xp.mean((100.0 * xp.abs(h3) / xp.abs(h1)) ** 2),
            "level": (xp.mean(g) - self.gain_db) ** 2,
        }

    def __call__(self, u):
        """The loss; the problem itself is the (value-hashable) loss function given to the engine."""
        return self.loss(u)

    def loss(self, u):
        return self.weighted(self.loss_terms(u))

    def weighted(self, t):
        wp, wg, wh, wlv = self.weights
        return wp * t["phase"] + wg * t["gain"] + wh * t["harmonics"] + wlv * t["level"]

    def config(self) -> dict:
        return dict(omega_l=self.omega_l, omega_h=self.omega_h, beta=self.beta, M=self.M, N=self.N,
                    weights=dict(zip(("phase", "gain", "harmonics", "level"), self.weights)), gain_db=self.gain_db,
                    n_points=self.n_points, harmonic_points=self.harmonic_points, max_corner=self.max_corner)


def cglp_loss(u, *, omega_l, omega_h, beta, M, N, weights=None, gain_db=0.0, n_points=N_METRIC_POINTS,
              harmonic_points=11, max_corner=None):
    """The tuner's loss at unconstrained parameters ``u`` (6,) (module docstring); jittable."""
    max_corner = 1e6 * omega_h if max_corner is None else max_corner
    return _make_problem(omega_l, omega_h, beta, M, N, weights, gain_db, n_points, harmonic_points,
                         max_corner).loss(u)


def _make_problem(omega_l, omega_h, beta, M, N, weights, gain_db, n_points, harmonic_points, max_corner):
    w = dict(DEFAULT_WEIGHTS)
    if weights:
        unknown = set(weights) - set(w)
        if unknown:
            raise ValueError(f"weights: unknown term(s) {sorted(unknown)}; allowed {sorted(w)}")
        w.update(weights)
    for k, v in w.items():
        check_finite(f"weights[{k!r}]", v)
        if float(v) < 0:
            raise ValueError(f"weights[{k!r}] must be >= 0, got {v}")
    if w["phase"] <= 0:
        raise ValueError("weights['phase'] must be > 0 (the phase slope is the target)")
    return _Problem(float(omega_l), float(omega_h), float(beta), M, N,
                    tuple(float(w[k]) for k in ("phase", "gain", "harmonics", "level")),
                    float(gain_db), n_points, harmonic_points, float(max_corner))


# ----------------------------------------------------------------------------- result
@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Result of :func:`tune_cglp` (a frozen dataclass). Frequencies in rad/s.

    The tuned design is the best point (smallest loss) found over all starts and steps.
    ``slope``, ``slope_ratio``, ``phase_residual_deg`` and ``gain_spread_db`` (properties)
    repeat ``metrics``; ``params`` is the dict of the six element parameters; ``cglp()``
    builds the tuned element as a :class:`cloc_jax.CgLp` and ``to_dict()`` gives a JSON-able
    dict.

    Attributes
    ----------
    zeta, eta : float
        Tuned ratios of successive zeros / poles of ``Q`` (eq. (Q)), > 1.
    gamma : float
        Tuned reset coefficient of the FORE, in (-1, 1).
    omega_r : float
        Tuned FORE corner, rad/s.
    omega_f : float
        Lead filter pole, rad/s (held at its start value unless tuned).
    kappa : float
        Tuned lead zero factor (zero at ``kappa omega_r``), > 0.
    M, N : int
        Numbers of zeros and poles of ``Q`` (held during the run).
    omega_l, omega_h : float
        The band, rad/s (``omega_l`` is also the first corner of ``Q``).
    beta : float
        The target imaginary order.
    loss, start_loss : float
        Weighted loss (``weights`` of :func:`tune_cglp`) at the tuned design and at the start
        point, recomputed in float64 numpy.
    history : tuple of float
        Per optimizer step, the smallest current loss over the live starts (``steps`` entries).
    metrics, start_metrics : DFMetrics
        :class:`cloc_jax.DFMetrics` of the tuned and of the start design on 41 points over the
        band, from the closed-form DF of the module docstring (tests check it against
        :func:`cloc_jax.cglp_metrics`, which goes through the library's CgLp blocks).
    start : dict
        The start values of ``zeta, eta, gamma, omega_r, kappa, omega_f`` (start 0), after a
        free ``zeta``/``eta`` outside its feasible range was moved inside.
    free : tuple of str
        The tuned parameter names, in the order ``zeta, eta, gamma, omega_r, kappa, omega_f``.
    loss_terms, start_loss_terms : dict
        Unweighted loss terms at the tuned design and the start point: ``phase`` (deg^2),
        ``gain`` (dB^2), ``harmonics`` (%^2), ``level`` (dB^2).
    steps : int
        Optimizer steps done (those of a resumed checkpoint included).
    status : str
        ``"max_steps"``, ``"converged"`` (``tol`` met) or ``"interrupted"``.
    seed, n_starts : int
        The seed and the number of starts of the run.
    failed_starts : int
        Starts frozen because their loss or gradient became NaN/inf (a RuntimeWarning says so).
    config : dict
        The run's settings (problem, start, free, optimiser), as written to checkpoints;
        left out of the repr.
    """

    zeta: float
    eta: float
    gamma: float
    omega_r: float
    omega_f: float
    kappa: float
    M: int
    N: int
    omega_l: float
    omega_h: float
    beta: float
    loss: float
    start_loss: float
    history: tuple
    metrics: DFMetrics
    start_metrics: DFMetrics
    start: dict
    free: tuple
    loss_terms: dict
    start_loss_terms: dict
    steps: int
    status: str
    seed: int
    n_starts: int
    failed_starts: int
    config: dict = dataclasses.field(repr=False, default_factory=dict)

    @property
    def slope(self) -> float:
        return self.metrics.slope

    @property
    def slope_ratio(self) -> float:
        return self.metrics.slope_ratio

    @property
    def phase_residual_deg(self) -> float:
        return self.metrics.phase_residual_deg

    @property
    def gain_spread_db(self) -> float:
        return self.metrics.gain_spread_db

    @property
    def params(self) -> dict:
        return {k: getattr(self, k) for k in PARAM_NAMES}

    def cglp(self) -> CgLp:
        """The tuned element as a :class:`cloc_jax.CgLp` (with its shaping filter)."""
        sf = shaping_filter(self.omega_l, self.zeta, self.eta, self.M, self.N, self.omega_r)
        return cglp(self.omega_r, self.gamma, self.omega_f, kappa=self.kappa, shaping=sf)

    def to_dict(self) -> dict:
        return {
            "params": dict(self.params, M=self.M, N=self.N),
            "problem": dict(omega_l=self.omega_l, omega_h=self.omega_h, beta=self.beta),
            "metrics": self.metrics.as_dict(),
            "start": dict(self.start),
            "start_metrics": self.start_metrics.as_dict(),
            "loss": self.loss, "start_loss": self.start_loss, "loss_terms": dict(self.loss_terms),
            "start_loss_terms": dict(self.start_loss_terms),
            "free": list(self.free), "steps": self.steps, "status": self.status, "seed": self.seed,
            "n_starts": self.n_starts, "failed_starts": self.failed_starts,
            "history": list(self.history), "config": self.config,
        }

    def __repr__(self) -> str:
        m = self.metrics
        return (f"TuneResult(zeta={self.zeta:.4g}, eta={self.eta:.4g}, gamma={self.gamma:.4g}, "
                f"omega_r={self.omega_r:.4g}, kappa={self.kappa:.4g}, omega_f={self.omega_f:.4g}, M={self.M}, "
                f"N={self.N}; slope_ratio={m.slope_ratio:.4f}, phase_residual_deg={m.phase_residual_deg:.3f}, "
                f"gain_spread_db={m.gain_spread_db:.3f}; loss {self.start_loss:.4g} -> {self.loss:.4g}, "
                f"{self.steps} steps, {self.status})")


# ----------------------------------------------------------------------------- tuner
def _default_start(omega_l, omega_h, beta):
    """zeta0, eta0 from eq. (calG): Q's mean phase slope (pi/2)(1/log10 zeta - 1/log10 eta) set
    to 1.75 beta ln 10 with eta = zeta^2 (the printed designs have calG / (beta ln 10) = 1.7-1.8)."""
    lz = (math.pi / 4) / (1.75 * beta * math.log(10.0))
    zeta0 = 10.0**lz
    return zeta0, zeta0**2


def tune_cglp(omega_l, omega_h, beta, M: int | None = None, N: int | None = None, *, zeta=None, eta=None,
              gamma=None, omega_r=None, kappa=None, omega_f=None, free: Sequence[str] | None = None,
              fixed: Sequence[str] = (), weights: Mapping | None = None, gain_db=None, steps: int = 1500,
              n_starts: int = 8, learning_rate: float | None = None, optimizer=None, optimizer_name=None,
              seed: int = 0, tol: float | None = None, patience: int = 200, chunk: int = 50,
              n_points: int = N_METRIC_POINTS, harmonic_points: int = 11, max_corner=None,
              callback: Callable | None = None, checkpoint=None, checkpoint_every: int | None = None,
              resume=None) -> TuneResult:
    """Tune a shaped-reset CgLp so that its DF approximates ``s^(j beta)`` on ``[omega_l, omega_h]``.

    Parameters
    ----------
    omega_l, omega_h : float
        Band in rad/s, ``0 < omega_l < omega_h``.
    beta : float
        Imaginary order, > 0: target phase slope ``beta ln 10`` rad/decade (offset free).
    M, N : int, optional
        Numbers of zeros and poles of ``Q`` (static, ``2 <= M <= N``). Default: design step 6
        at the start point (module docstring), then held.
    zeta, eta, gamma, omega_r, kappa, omega_f : float, optional
        Start values (fixed values for names in ``fixed``). Defaults: zeta, eta from eq.
        (calG) (:func:`_default_start`), gamma 0, omega_r = omega_l and omega_f = 10 omega_h
        (design step 7), kappa = :func:`cloc_jax.default_kappa` (gamma).
    free : sequence of str, optional
        Names to tune; default ``zeta, eta, gamma, omega_r, kappa`` (omega_f held).
    fixed : sequence of str
        Names removed from ``free`` (held at their start values).
    weights : mapping, optional
        Loss weights ``phase`` (per deg^2), ``gain`` (per dB^2), ``harmonics`` (per %^2),
        ``level`` (per dB^2, mean gain minus ``gain_db``); defaults :data:`DEFAULT_WEIGHTS`.
    gain_db : float, optional
        Target mean DF gain for the ``level`` term (giving it switches ``level`` on with
        weight 1 unless ``weights`` says otherwise).
    steps : int
        Optimizer steps, >= 1 (default 1500); the default optimizer's learning rate warms up
        over the first 5 % and decays (cosine) to 1 % of its peak at ``steps``.
    n_starts : int
        Starts run at once (vmapped), >= 1 (default 8): start 0 is the given start point, the
        others are drawn around it (normal perturbations of the unconstrained coordinates of
        the free parameters) from ``jax.random.PRNGKey(seed)``.
    learning_rate : float, optional
        Peak learning rate of the default optimizer (Adam on a warm-up + cosine schedule) in
        the unconstrained coordinates, > 0; default 0.05. Not allowed with ``optimizer``.
    optimizer : optax.GradientTransformation, optional
        Any optax optimizer, used instead of the default (e.g. ``optax.chain(optax.clip(1.0),
        optax.adam(1e-2))``); its state goes into the checkpoints. Default None: Adam on the
        schedule above.
    optimizer_name : str, optional
        A name for a custom ``optimizer``, recorded in the checkpoint configuration; required
        with ``optimizer`` and ``checkpoint`` or ``resume``: a resume refuses a checkpoint
        whose optimizer name or state structure differs (code cannot be compared across
        processes; the rule is in :mod:`cloc_jax._tune_session`).
    seed : int
        Seed of the start perturbations, >= 0 (default 0).
    tol : float, optional
        Early stopping (``status="converged"``) when the best loss fell by less than
        ``tol * |loss|`` over the last ``patience`` steps (checked between chunks); > 0.
        Default None: run all ``steps``.
    patience : int
        Steps of the early-stopping window, >= 1 (default 200).
    max_corner : float, optional
        Upper bound (rad/s) on every corner of ``Q``, > ``omega_h``; default ``1e6 omega_h``.
    n_points : int
        Number of log-spaced frequencies over ``[omega_l, omega_h]`` (ends included) on which
        the phase, gain and level terms are evaluated, >= 3; default 41.
    harmonic_points : int
        Number of log-spaced frequencies over ``[omega_l/10, omega_l]`` for the harmonics
        term, >= 1; default 11.
    chunk : int
        Steps per jitted chunk, >= 1 (default 50): progress, checkpoints, early stopping and
        Ctrl-C act between chunks.
    callback : callable, optional
        ``callback(step, steps, best_loss)``, called after every chunk.
    checkpoint : str or path, optional
        Checkpoint JSON file, written atomically when interrupted and, with
        ``checkpoint_every``, every ``checkpoint_every`` steps (at chunk ends) and at the end.
    checkpoint_every : int, optional
        Steps between checkpoints, >= 1; needs ``checkpoint``. Default None: the checkpoint
        is written only on Ctrl-C.
    resume : str, path or mapping, optional
        A checkpoint (file or its loaded dict) to continue; its problem and settings must equal
        this call's and its state must fit the run, else a ValueError names the file and what
        differs (the resume rule of :mod:`cloc_jax._tune_session`). The resumed run equals the
        uninterrupted one bit for bit.

    Returns
    -------
    TuneResult

    Raises
    ------
    ValueError
        Bad band, ``beta <= 0``, a parameter outside its range (the message names it), unknown
        names in ``free``/``fixed`` or ``weights``, infeasible fixed parameters, NaN loss at the
        start point, ``learning_rate`` with ``optimizer``, a checkpoint of another problem or
        with contents that do not fit the run.
    TypeError
        A count that is not an int, ``optimizer`` not an ``optax.GradientTransformation``,
        ``free``/``fixed`` given as one string.
    FloatingPointError
        The loss or its gradient became NaN/inf at every start.
    TuneInterrupted
        On Ctrl-C; ``.result`` is the best result so far (also checkpointed if asked).
    """
    session = cglp_session(omega_l, omega_h, beta, M, N, zeta=zeta, eta=eta, gamma=gamma, omega_r=omega_r,
                           kappa=kappa, omega_f=omega_f, free=free, fixed=fixed, weights=weights, gain_db=gain_db,
                           steps=steps, n_starts=n_starts, learning_rate=learning_rate, optimizer=optimizer,
                           optimizer_name=optimizer_name, seed=seed, tol=tol, patience=patience, chunk=chunk,
                           n_points=n_points, harmonic_points=harmonic_points, max_corner=max_corner,
                           checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume)
    return session.run(callback)


def cglp_session(omega_l, omega_h, beta, M: int | None = None, N: int | None = None, *, zeta=None, eta=None,
                 gamma=None, omega_r=None, kappa=None, omega_f=None, free: Sequence[str] | None = None,
                 fixed: Sequence[str] = (), weights: Mapping | None = None, gain_db=None, steps: int = 1500,
                 n_starts: int = 8, learning_rate: float | None = None, optimizer=None, optimizer_name=None,
                 seed: int = 0, tol: float | None = None, patience: int = 200, chunk: int = 50,
                 n_points: int = N_METRIC_POINTS, harmonic_points: int = 11, max_corner=None, checkpoint=None,
                 checkpoint_every: int | None = None, resume=None) -> TuningSession:
    """A validated, ready :func:`tune_cglp` run that has not started: ``cglp_session(...).run(callback)``
    is ``tune_cglp(..., callback=callback)``. Every argument is checked (and the resume file
    read) here, so a caller can write its own files between the two steps (``cloc-jax tune``
    writes ``run.json`` only for a run that can start). Arguments, errors: :func:`tune_cglp`."""
    require_x64("tune_cglp")
    wl, wh = check_band(omega_l, omega_h)
    beta = check_beta(beta)
    run = check_run_settings(steps=steps, n_starts=n_starts, chunk=chunk, seed=seed, patience=patience,
                             learning_rate=learning_rate, tol=tol, checkpoint=checkpoint,
                             checkpoint_every=checkpoint_every, optimizer=optimizer, optimizer_name=optimizer_name,
                             default_learning_rate=0.05)
    for what, names in (("free", free), ("fixed", fixed)):
        if isinstance(names, str):
            raise TypeError(f"{what} must be a sequence of parameter names, got the string {names!r} "
                            f"(write {what}=({names!r},))")
    free = tuple(DEFAULT_FREE if free is None else free)
    for name in tuple(free) + tuple(fixed):
        if name not in PARAM_NAMES:
            raise ValueError(f"unknown parameter {name!r} in free/fixed; allowed {PARAM_NAMES}")
    free = tuple(n for n in PARAM_NAMES if n in free and n not in fixed)
    if not free:
        raise ValueError("no parameter left to tune: free minus fixed is empty")

    for nm, v in (("zeta", zeta), ("eta", eta), ("gamma", gamma), ("omega_r", omega_r), ("kappa", kappa),
                  ("omega_f", omega_f), ("gain_db", gain_db), ("max_corner", max_corner)):
        check_real(nm, v, optional=True)
    # start point (paper design steps 5-7 where not given)
    z0, e0 = _default_start(wl, wh, beta)
    zeta = z0 if zeta is None else zeta
    eta = e0 if eta is None else eta
    gamma = 0.0 if gamma is None else gamma
    omega_r = wl if omega_r is None else omega_r
    omega_f = 10.0 * wh if omega_f is None else omega_f
    check_range("gamma", gamma, -1.0, 1.0, lo_open=True, hi_open=True)
    kappa = float(default_kappa(gamma)) if kappa is None else kappa
    for nm, v in (("zeta", zeta), ("eta", eta)):
        check_range(nm, v, 1.0, float("inf"), lo_open=True, hi_open=True)
    check_positive("omega_r", omega_r, unit="rad/s")
    check_positive("omega_f", omega_f, unit="rad/s")
    check_positive("kappa", kappa)
    start = dict(zeta=float(zeta), eta=float(eta), gamma=float(gamma), omega_r=float(omega_r), kappa=float(kappa),
                 omega_f=float(omega_f))

    if M is None or N is None:
        M6, N6 = step6_orders(wl, wh, start["zeta"], start["eta"])
        M = M6 if M is None else M
        N = max(N6, M) if N is None else N
    M = check_int("M", M, minimum=2)
    N = check_int("N", N, minimum=2)
    if M > N:
        raise ValueError(f"M must be <= N for a proper Q(s), got M={M}, N={N}")

    if gain_db is not None:
        check_finite("gain_db", gain_db)
        weights = {"level": 1.0, **(weights or {})}
    max_corner = 1e6 * wh if max_corner is None else max_corner
    check_positive("max_corner", max_corner, unit="rad/s")
    if not max_corner > wh:
        raise ValueError(f"max_corner must be > omega_h={wh} rad/s, got {max_corner}")
    prob = _make_problem(wl, wh, beta, M, N, weights, 0.0 if gain_db is None else gain_db,
                         check_int("n_points", n_points, minimum=3),
                         check_int("harmonic_points", harmonic_points, minimum=1), max_corner)

    # design step 6 (lower bound) and max_corner (upper bound) on the ratios; a free start
    # outside is moved inside, an infeasible fixed value is an error
    for nm, lo, hi, order in (("zeta", prob.zeta_min, prob.zeta_max, "M"), ("eta", prob.eta_min, prob.eta_max, "N")):
        k = M if nm == "zeta" else N
        if not lo * (1 + 1e-9) < start[nm] < hi * (1 - 1e-9):
            if nm not in free:
                raise ValueError(
                    f"fixed {nm}={start[nm]} is infeasible with {order}={k}: design step 6 (omega_l {nm}^({order}-1) "
                    f">= omega_h) and max_corner={max_corner:.6g} rad/s need {lo:.6g} < {nm} < {hi:.6g}; change "
                    f"{order}, {nm} or max_corner")
            start[nm] = lo * (hi / lo) ** (0.25 if start[nm] <= lo else 0.75)

    u0 = prob.to_u(start)
    mask = np.array([1.0 if n in free else 0.0 for n in PARAM_NAMES])
    start_error = f"the loss is NaN/inf at the start point {start} (M={M}, N={N}); choose another start"

    problem = dict(kind="tune_cglp", problem=prob.config(), start=start, free=list(free))
    session = TuningSession(
        run, prob, u0, mask, _SPREAD * mask, problem,  # prob: hashable by value, so repeated runs reuse the chunk
        lambda st: _result(prob, st, start, free, session.config), start_error=start_error, resume=resume,
        name="tune_cglp")
    return session


def _result(prob: _Problem, st: EngineState, start, free, config) -> TuneResult:
    i = st.best_index
    u_start = prob.to_u(start)
    u = u_start if not np.isfinite(st.best_loss[i]) else st.best_U[i]  # (start: interrupted before a chunk ended)
    p = {k: float(v) for k, v in zip(PARAM_NAMES, prob.to_params(u, np))}
    terms = {k: float(v) for k, v in prob.loss_terms(u, np).items()}
    start_terms = {k: float(v) for k, v in prob.loss_terms(u_start, np).items()}
    wsum = lambda t: sum(w * t[k] for w, k in zip(prob.weights, ("phase", "gain", "harmonics", "level")))
    best, loss0 = wsum(terms), wsum(start_terms)
    # metrics from the closed-form DF in numpy (tests check it against cloc_jax.cglp_metrics,
    # which goes through the library's state-space blocks)
    w = metric_grid(prob.omega_l, prob.omega_h, N_METRIC_POINTS)
    df = dict(omega_l=prob.omega_l, M=prob.M, N=prob.N, xp=np)
    metrics = df_metrics(w, cglp_df(w, *(p[k] for k in PARAM_NAMES), **df), prob.beta)
    m0 = df_metrics(w, cglp_df(w, *(start[k] for k in PARAM_NAMES), **df), prob.beta)
    failed = int((~st.alive).sum())  # (the session warns about them)
    return TuneResult(**p, M=prob.M, N=prob.N, omega_l=prob.omega_l, omega_h=prob.omega_h, beta=prob.beta,
                      loss=best, start_loss=loss0, history=tuple(st.history), metrics=metrics, start_metrics=m0,
                      start=dict(start), free=tuple(free), loss_terms=terms, start_loss_terms=start_terms,
                      steps=st.step, status=st.status,
                      seed=config["seed"], n_starts=config["n_starts"], failed_starts=failed, config=config)
