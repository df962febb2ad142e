"""Reference signals for the time-domain simulator, each a small linear generator.

Every reference is written as a two-state linear generator ``w' = S w``, ``r = w[0]``, so the
simulator can augment the closed loop with it and discretize the pair exactly:

- :func:`step`: ``w = [A, 0]``, ``S = [[0, 1], [0, 0]]`` (the slope stays 0): ``r(t) = A`` for ``t >= 0``.
- :func:`sine`: ``w = A [sin(omega t + phase), cos(omega t + phase)]``, ``S = [[0, omega], [-omega, 0]]``.
- :func:`sampled`: samples ``values[i]`` at ``t = i * dt``. Hold order (``hold=``):
  ``"foh"`` (default, first-order hold): ``r`` is linear between samples, i.e. the
  piecewise-linear interpolant; ``"zoh"``: ``r`` holds the last sample. On each simulator step
  the generator is re-initialized to ``[r(t_k), slope]`` with ``slope = (r(t_{k+1}) - r(t_k))/dt``
  (FOH) or ``0`` (ZOH), where ``r(t_k)`` is the hold evaluated at the simulator grid. This is
  exact when the sample spacing is an integer multiple of the simulator's ``dt``; otherwise
  the FOH reference is re-interpolated linearly between grid points. Before the first sample
  the first value is used, after the last sample the last value is held.

A plain array given to :func:`cloc_jax.simulate` is ``sampled(values, dt)`` with the
simulator's ``dt``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass, static
from ._validate import as_float_array, check_finite, check_positive, check_scalar, is_concrete

__all__ = ["Reference", "as_reference", "sampled", "sine", "step"]


@pytree_dataclass
class Reference:
    """A reference signal as a two-state generator (see the module docstring).

    ``amplitude``, ``omega`` (rad/s), ``phase`` (rad) and ``values`` are leaves (differentiable);
    ``kind``, ``hold`` and ``sample_dt`` are static. Build it with :func:`step`, :func:`sine` or
    :func:`sampled` (they validate); calling it, ``ref(t)``, gives ``r(t)`` as numpy.

    Attributes
    ----------
    amplitude : jax.Array
        0-d float64: the step height (``step``) or the sine's amplitude (``sine``); 1 for
        ``sampled``.
    omega : jax.Array
        0-d float64, the sine's angular frequency in rad/s; 0 for ``step`` and ``sampled``.
    phase : jax.Array
        0-d float64, the sine's phase in rad; 0 for ``step`` and ``sampled``.
    values : jax.Array or None
        ``sampled`` only: the samples, float64 of shape ``(n_samples,)``, sample ``i`` at
        ``t = i sample_dt``; None otherwise.
    kind : {"step", "sine", "sampled"}
        The signal (static; default ``"step"``).
    hold : {"foh", "zoh"}
        ``sampled`` only: first-order (linear interpolation) or zero-order hold (static;
        default ``"foh"``).
    sample_dt : float
        ``sampled`` only: the sample spacing in s (static; 0 otherwise).
    """

    amplitude: jax.Array
    omega: jax.Array
    phase: jax.Array
    values: jax.Array | None = None
    kind: str = static(default="step")
    hold: str = static(default="foh")
    sample_dt: float = static(default=0.0)

    def generator(self):
        """``(S, w0)``: ``w' = S w``, ``r = w[0]``, ``w(0) = w0`` (for ``sampled``: the FOH shape)."""
        if self.kind == "sine":
            w = self.omega
            S = jnp.array([[0.0, 1.0], [-1.0, 0.0]]) * w
            w0 = self.amplitude * jnp.stack([jnp.sin(self.phase), jnp.cos(self.phase)])
        else:
            S = jnp.array([[0.0, 1.0], [0.0, 0.0]])
            w0 = jnp.stack([jnp.asarray(self.amplitude, jnp.float64), jnp.zeros(())])
        return S, w0

    def grid_values(self, n_steps: int, dt):
        """``r`` at ``t_k = k dt``, ``k = 0..n_steps`` (jnp; for ``sampled`` the hold at the grid)."""
        t = jnp.arange(n_steps + 1) * dt
        if self.kind == "step":
            return jnp.full(t.shape, 1.0) * self.amplitude
        if self.kind == "sine":
            return self.amplitude * jnp.sin(self.omega * t + self.phase)
        tp = jnp.arange(self.values.shape[0]) * self.sample_dt
        if self.hold == "foh":
            return jnp.interp(t, tp, self.values)
        idx = jnp.clip(jnp.floor(t / self.sample_dt + 1e-9).astype(jnp.int64), 0, self.values.shape[0] - 1)
        return self.values[idx]

    def __call__(self, t):
        """``r(t)`` (numpy, for plots and tests)."""
        t = np.asarray(t, dtype=float)
        a = float(self.amplitude)
        if self.kind == "step":
            return np.where(t >= 0, a, 0.0)
        if self.kind == "sine":
            return a * np.sin(float(self.omega) * t + float(self.phase))
        v = np.asarray(self.values)
        tp = np.arange(v.size) * self.sample_dt
        if self.hold == "foh":
            return np.interp(t, tp, v)
        idx = np.clip(np.floor(t / self.sample_dt + 1e-9).astype(int), 0, v.size - 1)
        return v[idx]

    @property
    def scale(self):
        """A magnitude of the reference (for divergence bounds)."""
        if self.kind == "sampled":
            return jnp.max(jnp.abs(self.values))
        return jnp.abs(self.amplitude)

    def __repr__(self) -> str:
        if self.kind == "sine":
            return f"sine(freq_hz={float(self.omega) / (2 * np.pi):g}, amplitude={float(self.amplitude):g})"
        if self.kind == "sampled":
            return f"sampled({self.values.shape[0]} samples, dt={self.sample_dt:g}, hold={self.hold!r})"
        return f"step(amplitude={float(self.amplitude):g})"


def step(amplitude=1.0) -> Reference:
    """Step ``r(t) = amplitude`` for ``t >= 0`` (finite amplitude).

    Parameters
    ----------
    amplitude : float
        Step height (scalar, finite; default 1). Negative steps are allowed.

    Returns
    -------
    Reference
        ``kind="step"``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> cloc_jax.step(2.0)(np.array([-1.0, 0.0, 1.0]))
    array([0., 2., 2.])
    """
    check_scalar("amplitude", amplitude)
    check_finite("amplitude", amplitude)
    a = as_float_array("amplitude", amplitude)
    return Reference(a, jnp.zeros(()), jnp.zeros(()), None, kind="step")


def sine(freq_hz, amplitude=1.0, phase=0.0) -> Reference:
    """Sine ``r(t) = amplitude sin(2 pi freq_hz t + phase)``; ``freq_hz > 0`` Hz, phase in rad.

    Parameters
    ----------
    freq_hz : float
        Frequency in Hz, > 0 (stored as ``omega = 2 pi freq_hz`` rad/s).
    amplitude : float
        Amplitude (scalar, finite; default 1).
    phase : float
        Phase in rad (finite; default 0).

    Returns
    -------
    Reference
        ``kind="sine"``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> r = cloc_jax.sine(50.0)
    >>> r, round(float(r.omega), 4), float(r(0.005))  # a quarter period: the crest
    (sine(freq_hz=50, amplitude=1), 314.1593, 1.0)
    """
    for name, v in (("freq_hz", freq_hz), ("amplitude", amplitude), ("phase", phase)):
        check_scalar(name, v)
    check_positive("freq_hz", freq_hz, unit="Hz")
    check_finite("amplitude", amplitude)
    check_finite("phase", phase)
    f = as_float_array("freq_hz", freq_hz)
    return Reference(as_float_array("amplitude", amplitude), 2 * jnp.pi * f, as_float_array("phase", phase),
                     None, kind="sine")


def sampled(values, dt, hold: str = "foh") -> Reference:
    """Sampled reference ``values[i]`` at ``t = i dt`` (s), held with ``hold`` ``"foh"`` or ``"zoh"``.

    See the module docstring for how the hold meets the simulator's grid.

    Parameters
    ----------
    values : array_like
        The samples, 1-D, non-empty, finite. Before the first sample the first value applies,
        after the last one the last value is held.
    dt : float
        Sample spacing in s, > 0 (exact in the simulator when it is an integer multiple of
        the simulator's step).
    hold : {"foh", "zoh"}
        ``"foh"`` (default): linear interpolation between samples; ``"zoh"``: the last sample
        is held until the next.

    Returns
    -------
    Reference
        ``kind="sampled"``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> t = np.array([0.05, 0.15, 1.0])
    >>> cloc_jax.sampled([0.0, 1.0, 2.0], 0.1)(t)
    array([0.5, 1.5, 2. ])
    >>> cloc_jax.sampled([0.0, 1.0, 2.0], 0.1, hold="zoh")(t)
    array([0., 1., 2.])
    """
    if hold not in ("foh", "zoh"):
        raise ValueError(f"hold must be 'foh' (first-order, linear) or 'zoh' (zero-order), got {hold!r}")
    check_positive("dt", dt, unit="s")
    v = as_float_array("values", values)
    if v.ndim != 1 or v.shape[0] < 1:
        raise ValueError(f"values must be a non-empty 1-D array of samples, got shape {v.shape}")
    check_finite("values", v)
    return Reference(jnp.ones(()), jnp.zeros(()), jnp.zeros(()), v, kind="sampled", hold=hold,
                     sample_dt=float(dt))


def as_reference(obj, dt) -> Reference:
    """A :class:`Reference`, or an array of samples at the simulator's ``dt`` (FOH)."""
    if isinstance(obj, Reference):
        return obj
    if isinstance(obj, (str, bytes)) or obj is None:
        raise TypeError(f"reference must be cloc_jax.step(), sine(), sampled() or an array, got {obj!r}")
    if is_concrete(dt):
        return sampled(obj, float(dt))
    raise TypeError("an array reference needs a concrete dt; wrap it with cloc_jax.sampled(values, dt)")
