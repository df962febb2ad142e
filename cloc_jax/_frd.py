"""Plants given only as frequency-response data (a measured FRF): :class:`FRDPlant`.

An :class:`FRDPlant` holds ``P(j omega_k)`` on a grid ``omega_k`` (rad/s, sorted, > 0) and an
optional input delay. It stands in for an :class:`cloc_jax.LTI` plant wherever only the plant's
frequency response enters: the open-loop HOSIDFs, the margins, the closed-loop HOSIDFs and
everything built on them (pseudo-sensitivity, sigma measures), and the H_beta curves. What needs
states (the simulator, :func:`cloc_jax.closed_loop`, the base linear loop's eigenvalues,
``to_control`` of a loop, the H_beta decision) raises a TypeError naming ``plant``.

Values (ours; a documented choice, not taken from a source):

- On the grid (``|omega - omega_k| <= 1e-12 omega_k``) the stored value ``P(j omega_k)`` itself,
  bit for bit (the delay is in the stored value).
- Between grid points a cubic Hermite interpolation in ``x = log omega`` of the log-magnitude
  ``log|P_0|`` and of the unwrapped phase ``angle P_0`` of the delay-free part
  ``P_0 = P e^{j omega tau}``, then ``P = exp(log|P_0| + j angle P_0) e^{-j omega tau}``. The
  slopes at the nodes are those of the parabola through each node and its two neighbours
  (one-sided at the ends; two points: linear). Log-magnitude and phase are smooth, nearly
  linear functions of ``log omega`` for rational plants (exactly linear for ``k/s^m``), which a
  complex linear interpolation is not; factoring out the delay keeps its fast phase out of the
  interpolation. Error (ours, from Taylor expansions): with spacing ``h`` in ``log omega`` the
  interior slopes are off by ``h^2 y'''/6`` and the value by at most ``h^3 |y'''| / (36 sqrt 3)``
  (the Hermite basis ``h10 + h11 = t(1-t)(1-2t)`` peaks at ``1/(6 sqrt 3)``) plus
  ``3 h^4 |y''''| / 128`` (``1/384`` of the Hermite interpolant with exact slopes, ``1/48`` from the
  slope errors' change across the interval), for ``y`` the log-magnitude or the phase, to leading
  order in ``h`` (``h`` small against the width of the response's features: ``h << zeta`` at a
  resonance); in the first and last interval the one-sided slope is off by ``h^2 y'''/3``, which
  raises the first term to ``2 h^3 |y'''| / 27``. ``tests/_wip_frd.py`` checks both on a resonant
  plant (errors 0.7 to 0.93 of the bound at 100 to 400 points per decade). The interpolant is
  C1, so crossovers refine and differentiate through it (on the grid the value is the stored one
  and the derivative the interpolant's).
- Unwrapping needs phase steps below ``pi`` between neighbours: a lightly damped resonance
  needs several points across its width ``2 zeta omega_n``. A step above ``pi/2`` warns.
- Outside ``[omega_0, omega_last]`` (relative 1e-12) there are no values: concrete calls raise
  a ValueError naming the frequency and the range; under a trace the value is NaN.

Harmonics: the n-th open-loop HOSIDF needs ``P(j n omega)``, the closed-loop HOSIDFs
``P(j n omega)`` for every odd ``n <= n_max``. Between grid points they are interpolated; for
exact values give a grid that holds the harmonics (e.g. ``np.union1d(w, 3 * w, ...)``). A
harmonic above the grid raises, naming ``n`` and the highest input frequency the grid allows.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ._lti import FrequencyResponse, evaluate_many, named_lti
from ._pytree import pytree_dataclass, static
from ._validate import as_float_array, check_finite, check_scalar, is_concrete

__all__ = ["FRDPlant", "as_frd", "as_plant", "check_frd_range", "evaluate_blocks", "frd_values",
           "require_state_space"]

#: Relative distance within which a frequency is a grid point (the stored value is returned).
ON_GRID_RTOL = 1e-12


def _state_space_error(what: str) -> TypeError:
    return TypeError(
        f"{what} needs a state-space or transfer-function plant (cloc_jax.ss/tf/zpk, a python-control "
        "StateSpace/TransferFunction), but plant is frequency-response data (cloc_jax.FRDPlant), which has no "
        "states. The frequency-domain analysis (open_loop_hosidf, phase_margin, stability_margins, "
        "closed_loop_hosidf, pseudo_sensitivity, sigma_2, hbeta_curves) takes FRD plants.")


# what reads an FRD plant's matrices: closed_loop and everything built on it
_MATRIX_USERS = ("closed_loop (which the simulator, the base linear loop's eigenvalues, StabilityTerm and "
                 "to_control of a loop use)")


@pytree_dataclass
class FRDPlant(FrequencyResponse):
    """A plant known by its frequency response on a grid (measured FRF), with an input delay.

    A :class:`cloc_jax.FrequencyResponse` (it unpacks as ``mag, phase, omega``, ``.plot()``,
    ``.to_control()`` gives python-control's ``FrequencyResponseData``) that can also be
    evaluated between its grid points (module docstring: on the grid the stored value, between
    points a cubic Hermite interpolation of log-magnitude and unwrapped phase in
    ``log omega``, outside the grid an error). Give it to :func:`cloc_jax.make_loop` as the
    plant. A pytree: the values and the grid are leaves, the delay and the name static.

    Parameters
    ----------
    omega : array_like
        The grid in rad/s: 1-D, finite, > 0, at least 2 distinct points (sorted here, as
        python-control sorts; points closer than 1e-11 relative are refused).
    response : array_like
        Complex ``P_0(j omega)`` at ``omega``, the same shape; finite and non-zero (the
        log-magnitude is interpolated). Without the delay: the plant is ``P_0 e^{-s delay}``.
    delay : float
        Input delay in seconds, >= 0 (default 0), as :class:`cloc_jax.LTI` holds one; the stored
        values include it and the interpolation works on the delay-free part.
    name : str, optional
        A name for legends and python-control.

    Attributes
    ----------
    complex : jax.Array
        ``P(j omega) = P_0(j omega) e^{-j omega delay}`` on the grid, complex128, 1-D.
    omega : jax.Array
        The grid, rad/s, increasing.
    name : str or None
        The name (static).
    delay : float
        The input delay in seconds (static).

    Raises
    ------
    ValueError
        ``omega`` not 1-D, shorter than 2 points, not > 0 and finite, with repeated points;
        ``response`` of another shape, not finite or zero somewhere; ``delay`` < 0 or not finite.
    TypeError
        Non-numeric or traced ``omega``/``response``; complex ``omega``; ``name`` not a string.

    Warns
    -----
    RuntimeWarning
        The delay-free phase steps by more than ``pi/2`` between neighbouring points (the grid is
        too coarse for the interpolation; values on the grid stay exact).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import numpy as np, cloc_jax as cj
    >>> w = np.logspace(0, 3, 61)
    >>> P = cj.FRDPlant(w, 1 / (1j * w) ** 2)                  # the mass 1/s^2, measured
    >>> pre = cj.corners([10.0], [1000.0])
    >>> pm_data = cj.phase_margin(cj.make_loop(P, pre=pre, kp=1.0e4)).pm_deg
    >>> pm_model = cj.phase_margin(cj.make_loop(cj.tf([1.0], [1.0, 0.0, 0.0]), pre=pre, kp=1.0e4)).pm_deg
    >>> abs(pm_data - pm_model) < 1e-9
    True
    """

    delay: float = static(default=0.0)

    def __init__(self, omega, response, *, delay=0.0, name=None):
        if not is_concrete((omega, response)):
            raise TypeError("FRDPlant needs concrete omega and response (numbers, not traced values); build it "
                            "outside jit/grad (its leaves may be traced afterwards)")
        w = np.asarray(as_float_array("omega", omega), np.float64)
        r = np.asarray(as_float_array("response", response, allow_complex=True)).astype(np.complex128)
        if w.ndim != 1 or w.size < 2:
            raise ValueError(f"omega must be a 1-D grid of at least 2 frequencies (rad/s), got shape {w.shape}")
        if r.shape != w.shape:
            raise ValueError(f"response must have the shape of omega {w.shape} (one complex value per frequency), "
                             f"got {r.shape}")
        check_finite("omega", w)
        if np.any(w <= 0):
            raise ValueError(f"omega must be > 0 rad/s, got {float(w.min())!r}")
        check_finite("response", r)
        if np.any(r == 0):
            i = int(np.argmax(r == 0))
            raise ValueError(f"response must be non-zero (its log-magnitude is interpolated), got 0 at omega = "
                             f"{w[i]:.6g} rad/s")
        order = np.argsort(w, kind="stable")
        w, r = w[order], r[order]
        close = np.diff(w) <= 1e-11 * w[1:]
        if np.any(close):
            i = int(np.argmax(close))
            raise ValueError(f"omega must not repeat a frequency: {w[i]:.17g} and {w[i + 1]:.17g} rad/s are closer "
                             "than 1e-11 relative (drop or average the repeated measurement)")
        check_scalar("delay", delay)
        check_finite("delay", delay)
        tau = float(np.asarray(delay))
        if tau < 0:
            raise ValueError(f"delay must be >= 0 seconds, got {tau}")
        if name is not None and not isinstance(name, str):
            raise TypeError(f"name must be a string, got {type(name).__name__}")
        step = np.abs(np.diff(np.unwrap(np.angle(r))))
        if np.any(step > np.pi / 2):
            i = int(np.argmax(step))
            warnings.warn(
                f"FRDPlant: the phase of response steps by {step[i]:.3g} rad between omega = {w[i]:.6g} and "
                f"{w[i + 1]:.6g} rad/s: the grid is too coarse to interpolate between its points (unwrapping "
                "needs steps below pi; a resonance needs several points across its width). Values on the grid "
                "are exact.", RuntimeWarning, stacklevel=2)
        total = r * np.exp(-1j * w * tau) if tau else r
        object.__setattr__(self, "complex", jnp.asarray(total, jnp.complex128))
        object.__setattr__(self, "omega", jnp.asarray(w, jnp.float64))
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "delay", tau)

    @property
    def omega_range(self) -> tuple:
        """``(omega_min, omega_max)`` of the grid in rad/s (concrete plants)."""
        w = np.asarray(self.omega)
        return float(w[0]), float(w[-1])

    def __call__(self, s):
        """``P(s)`` at ``s = j omega`` (the data say nothing off the imaginary axis), complex128 jax array
        of the shape of ``s``; interpolated between grid points, a ValueError outside the grid."""
        s = as_float_array("s", s, allow_complex=True)
        if is_concrete(s):
            sv = np.asarray(s, np.complex128)
            if np.any(np.real(sv) != 0):
                raise ValueError("s must be on the imaginary axis (s = 1j * omega): an FRDPlant is known at "
                                 "frequencies only")
            check_frd_range("FRDPlant", self, np.imag(sv))
        return _values_compiled(self, jnp.imag(s))

    def frequency_response(self, omega) -> FrequencyResponse:
        """``P(j omega)`` at ``omega`` (rad/s, any shape) as a :class:`cloc_jax.FrequencyResponse`
        (interpolated between grid points; a ValueError outside the grid)."""
        omega = as_float_array("omega", omega)
        check_finite("omega", omega)
        check_frd_range("FRDPlant.frequency_response", self, omega)
        return FrequencyResponse(_values_compiled(self, omega), omega, name=self.name)

    # the simulator and closed_loop read state-space matrices: refuse them with the reason
    @property
    def A(self):
        raise _state_space_error(_MATRIX_USERS)

    @property
    def B(self):
        raise _state_space_error(_MATRIX_USERS)

    @property
    def C(self):
        raise _state_space_error(_MATRIX_USERS)

    @property
    def D(self):
        raise _state_space_error(_MATRIX_USERS)

    @property
    def n_states(self):
        raise _state_space_error(_MATRIX_USERS)

    def __repr__(self) -> str:
        w = np.asarray(self.omega) if is_concrete(self.omega) else None
        rng = "" if w is None else f", {w[0]:.4g}..{w[-1]:.4g} rad/s"
        d = f", delay={self.delay:g} s" if self.delay else ""
        return f"FRDPlant({np.size(self.omega)} frequencies{rng}{d}{'' if self.name is None else ', ' + self.name})"


def as_frd(obj, where: str = "plant") -> FRDPlant | None:
    """Frequency-response data as an :class:`FRDPlant` (an ``FRDPlant``, a
    :class:`cloc_jax.FrequencyResponse`, a python-control ``FrequencyResponseData``; errors name
    ``where``), None for anything else."""
    if isinstance(obj, FRDPlant):
        return obj
    if isinstance(obj, FrequencyResponse):
        return FRDPlant(np.reshape(np.asarray(obj.omega), -1), np.reshape(np.asarray(obj.complex), -1),
                        name=obj.name)
    if type(obj).__module__.startswith("control"):
        import control

        if isinstance(obj, control.FrequencyResponseData):
            return frd_from_control(obj, where)
    return None


def as_plant(obj):
    """A plant for :func:`cloc_jax.make_loop`: an :class:`FRDPlant` for frequency-response data
    (:func:`as_frd`), else :func:`cloc_jax.as_lti` (errors name ``plant``)."""
    frd = as_frd(obj, "plant")
    return named_lti("plant", obj) if frd is None else frd


def frd_from_control(sys, where: str = "sys", delay=0.0) -> FRDPlant:
    """A python-control ``FrequencyResponseData`` (SISO) as an :class:`FRDPlant`; ``delay`` (s) is added."""
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError(f"{where}: only SISO data are supported, got {sys.ninputs} inputs, {sys.noutputs} outputs")
    return FRDPlant(np.asarray(sys.omega, float), np.asarray(sys.frdata, complex).reshape(-1), delay=delay,
                    name=sys.name)


def _slopes(x, y):
    """``dy/dx`` at the nodes: the parabola through each node and its neighbours (one-sided at the ends)."""
    h = jnp.diff(x)
    dl = jnp.diff(y) / h
    if x.shape[0] == 2:
        return jnp.stack([dl[0], dl[0]])
    inner = (h[1:] * dl[:-1] + h[:-1] * dl[1:]) / (h[:-1] + h[1:])
    first = ((2 * h[0] + h[1]) * dl[0] - h[0] * dl[1]) / (h[0] + h[1])
    last = ((2 * h[-1] + h[-2]) * dl[-1] - h[-1] * dl[-2]) / (h[-1] + h[-2])
    return jnp.concatenate([first[None], inner, last[None]])


def frd_values(plant: FRDPlant, omega):
    """``P(j omega)`` of an :class:`FRDPlant` at real ``omega`` (any shape), traceable: the stored
    value on the grid, the interpolation of the module docstring between points, NaN outside."""
    w = jnp.asarray(omega, jnp.float64)
    grid, data, tau = plant.omega, plant.complex, plant.delay
    x = jnp.log(grid)
    free = data * jnp.exp(1j * grid * tau) if tau else data
    ym, yp = jnp.log(jnp.abs(free)), jnp.unwrap(jnp.angle(free))
    dm, dp = _slopes(x, ym), _slopes(x, yp)
    xq = jnp.log(jnp.where(w > 0, w, grid[0]))
    i = jnp.clip(jnp.searchsorted(x, xq, side="right") - 1, 0, grid.shape[0] - 2)
    h = x[i + 1] - x[i]
    t = (xq - x[i]) / h
    t2 = t * t
    t3 = t2 * t
    # cubic Hermite basis on [x_i, x_{i+1}]
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, 3 * t2 - 2 * t3, t3 - t2
    m = h00 * ym[i] + h10 * h * dm[i] + h01 * ym[i + 1] + h11 * h * dm[i + 1]
    p = h00 * yp[i] + h10 * h * dp[i] + h01 * yp[i + 1] + h11 * h * dp[i + 1]
    val = jnp.exp(m + 1j * p)
    if tau:
        val = val * jnp.exp(-1j * w * tau)
    k = jnp.where(t < 0.5, i, i + 1)
    on = jnp.abs(w - grid[k]) <= ON_GRID_RTOL * grid[k]
    # on the grid: the stored value, with the interpolant's derivative (crossover Newton steps need it)
    val = jnp.where(on, data[k] + (val - jax.lax.stop_gradient(val)), val)
    inside = (w > 0) & (w >= grid[0] * (1 - ON_GRID_RTOL)) & (w <= grid[-1] * (1 + ON_GRID_RTOL))
    return jnp.where(inside, val, jnp.nan)


_values_compiled = jax.jit(frd_values)  # one program per (grid length, shape); inlined under a trace


def evaluate_blocks(pairs) -> list:
    """:func:`cloc_jax._lti.evaluate_many` for blocks that may be :class:`FRDPlant`: the LTI blocks in
    one batched solve (exactly ``evaluate_many`` when there is no FRD), each FRD at ``Im s``."""
    pairs = list(pairs)
    if not any(isinstance(b, FRDPlant) for b, _ in pairs):
        return evaluate_many(pairs)
    lti = evaluate_many([(b, s) for b, s in pairs if not isinstance(b, FRDPlant)])
    out = []
    for b, s in pairs:
        out.append(frd_values(b, jnp.imag(jnp.asarray(s, jnp.complex128))) if isinstance(b, FRDPlant) else lti.pop(0))
    return out


def check_frd_range(where: str, block, omega, n=None) -> None:
    """Raise a ValueError naming the frequency and the range when an :class:`FRDPlant` is needed at
    ``omega`` (rad/s, concrete) outside its grid; ``n``: the harmonic number those frequencies are
    ``n`` times the input frequency of (for the message). No-op for other blocks or traced values."""
    if not isinstance(block, FRDPlant) or not is_concrete((block, omega)):
        return
    w = np.asarray(omega, np.float64).reshape(-1)
    if w.size == 0:
        return
    lo, hi = block.omega_range
    bad = ~((w >= lo * (1 - ON_GRID_RTOL)) & (w <= hi * (1 + ON_GRID_RTOL)))
    if not np.any(bad):
        return
    wb = float(w[np.argmax(bad)])
    if n is not None and n > 1:
        raise ValueError(
            f"{where}: the plant (FRDPlant) is needed at harmonic {n}: {n} x {wb / n:.6g} = {wb:.6g} rad/s, outside its "
            f"data's range [{lo:.6g}, {hi:.6g}] rad/s. The harmonics n omega need the plant there: keep omega <= "
            f"{hi / n:.6g} rad/s (= {hi:.6g} / {n}), lower n / n_max, or measure the plant up to {n} times the "
            "highest input frequency (a grid holding n omega gives exact values, between points they are "
            "interpolated)")
    raise ValueError(f"{where}: the plant (FRDPlant) is needed at omega = {wb:.6g} rad/s, outside its data's range "
                     f"[{lo:.6g}, {hi:.6g}] rad/s (no extrapolation: give frequencies inside the grid)")


def highest_odd(n_max: int) -> int:
    """The highest odd harmonic ``<= n_max`` (even harmonics of a reset loop vanish)."""
    return n_max if n_max % 2 else n_max - 1


def require_state_space(plant, what: str) -> None:
    """Raise the TypeError of an FRD plant when ``what`` needs a state-space plant."""
    if isinstance(plant, FRDPlant):
        raise _state_space_error(what)

