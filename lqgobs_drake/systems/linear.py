"""A linear robot's plant, sensors, filter and control law as Drake's C++ linear systems.

Each factory returns a small ``Diagram`` (a ``Multiplexer`` of its named inputs into an
``AffineSystem``, or an ``Integrator`` fed back through ``MatrixGain`` s) with the port names
of the Python system it stands for,
so the robot's loop is wired the same way either way. Evaluated in C++, they cost no Python
call at an integrator step, which is most of a team's simulation time otherwise
(docs/design.md, "Simulation cost").

* ``linear_plant``: ``ẋ = A x + B u + w`` (inputs ``"u"``, ``"motion_noise"``; output
  ``"state"``), the double integrator of ``robots.planar`` with its motion noise.
* ``linear_sensor``: ``z = H x + n`` (inputs ``"state"``, ``"measurement_noise"``; output
  ``"z"``), ``robots.planar.PositionSensor``.
* ``linear_filter``: ``x̂̇ = (A − K H) x̂ + K z + B u`` (inputs ``"z"``, ``"u"``; outputs
  ``"x_hat"`` and ``"rejected_measurements"``), the steady-state Kalman filter without the
  innovation gate of ``estimators.SteadyStateKalmanFilterSystem``: for a robot without sensor
  faults, whose measurements are the simulated Gaussian ones (finite, and rejected by that gate
  with probability 1e-9 per sample), so its count of rejected samples is a constant 0.
* ``linear_controller``: ``u = ū − L (x̂ − x̄) + E (c − c̄)`` (inputs ``"x_hat"``,
  ``"target"``; output ``"u"``), ``controller.LQGController``.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    AffineSystem,
    ConstantVectorSource,
    Integrator,
    MatrixGain,
    Multiplexer,
)

__all__ = ["linear_controller", "linear_filter", "linear_plant", "linear_sensor"]


def _inputs(builder: DiagramBuilder, inputs: dict):
    """A ``Multiplexer`` of the exported inputs ``{name: size}`` (in order); its output."""
    mux = builder.AddNamedSystem("inputs", Multiplexer(list(inputs.values())))
    for i, port in enumerate(inputs):
        builder.ExportInput(mux.get_input_port(i), port)
    return mux.get_output_port(0)


def _built(builder: DiagramBuilder, name: str) -> Diagram:
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram


def _stateless(inputs: dict, output: str, D, y0, *, name: str) -> Diagram:
    """``y = D [inputs] + y0`` exported as ``output``: an ``AffineSystem`` without state."""
    D = np.asarray(D, dtype=float)
    m, k = D.shape
    builder = DiagramBuilder()
    stacked = _inputs(builder, inputs)
    system = builder.AddNamedSystem(
        "affine", AffineSystem(np.zeros((0, 0)), np.zeros((0, k)), np.zeros(0),
                               np.zeros((m, 0)), D, np.asarray(y0, dtype=float)),
    )  # fmt: skip
    builder.Connect(stacked, system.get_input_port())
    builder.ExportOutput(system.get_output_port(), output)
    return _built(builder, name)


def _stateful(inputs: dict, output: str, A, B, x0, *, name: str, constants=None) -> Diagram:
    """``ẋ = A x + B [inputs]`` from ``x0``, the state exported as ``output``: an
    ``Integrator`` fed back through ``MatrixGain`` s. (An ``AffineSystem`` with a state would
    draw its random initial state from the generator that seeds the noise sources, and so
    shift every noise sample of a seeded run; an ``Integrator`` draws nothing.) ``constants``
    ``{name: value}``: constant outputs exported beside it."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n = A.shape[0]
    builder = DiagramBuilder()
    stacked = _inputs(builder, inputs)
    state = builder.AddNamedSystem("state", Integrator(n))
    state.set_default_integral_value(np.asarray(x0, dtype=float))
    drift = builder.AddNamedSystem("drift", MatrixGain(A))
    forcing = builder.AddNamedSystem("forcing", MatrixGain(B))
    total = builder.AddNamedSystem("sum", Adder(2, n))
    builder.Connect(state.get_output_port(), drift.get_input_port())
    builder.Connect(stacked, forcing.get_input_port())
    builder.Connect(drift.get_output_port(), total.get_input_port(0))
    builder.Connect(forcing.get_output_port(), total.get_input_port(1))
    builder.Connect(total.get_output_port(), state.get_input_port())
    builder.ExportOutput(state.get_output_port(), output)
    for port, value in (constants or {}).items():
        source = builder.AddNamedSystem(f"{port}_source", ConstantVectorSource(value))
        builder.ExportOutput(source.get_output_port(), port)
    return _built(builder, name)


def linear_plant(A, B, x0, *, name: str = "plant") -> Diagram:
    """``ẋ = A x + B u + w`` from the state ``x0`` (n,): ``A`` (n, n), ``B`` (n, m); inputs
    ``"u"`` (m) and ``"motion_noise"`` (n), output ``"state"`` (n)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = B.shape
    return _stateful(
        {"u": m, "motion_noise": n}, "state", A, np.hstack([B, np.eye(n)]), x0, name=name
    )


def linear_sensor(H, *, name: str = "sensors") -> Diagram:
    """``z = H x + n``: ``H`` (k, n); inputs ``"state"`` (n) and ``"measurement_noise"``
    (k), output ``"z"`` (k); no state."""
    H = np.asarray(H, dtype=float)
    k, n = H.shape
    return _stateless(
        {"state": n, "measurement_noise": k}, "z", np.hstack([H, np.eye(k)]), np.zeros(k),
        name=name,
    )  # fmt: skip


def linear_filter(A, B, H, K, x_hat0, *, name: str = "estimator") -> Diagram:
    """``x̂̇ = A x̂ + B u + K (z − H x̂)`` from ``x_hat0`` (n,): ``A`` (n, n), ``B`` (n, m),
    ``H`` (k, n), ``K`` (n, k); inputs ``"z"`` (k) and ``"u"`` (m), outputs ``"x_hat"`` (n)
    and ``"rejected_measurements"`` (1, always 0: module doc)."""
    A, B, H, K = (np.asarray(v, dtype=float) for v in (A, B, H, K))
    n, m = B.shape
    k = H.shape[0]
    return _stateful(
        {"z": k, "u": m}, "x_hat", A - K @ H, np.hstack([K, B]), x_hat0, name=name,
        constants={"rejected_measurements": np.zeros(1)},
    )  # fmt: skip


def linear_controller(L, E, *, x_bar=None, u_bar=None, c_bar=None,
                      name: str = "controller") -> Diagram:  # fmt: skip
    """``u = ū − L (x̂ − x̄) + E (c − c̄)``: ``L`` (m, n), ``E`` (m, d), offsets default 0;
    inputs ``"x_hat"`` (n) and ``"target"`` (d), output ``"u"`` (m); no state."""
    L, E = np.asarray(L, dtype=float), np.asarray(E, dtype=float)
    m, n = L.shape
    d = E.shape[1]
    x_bar = np.zeros(n) if x_bar is None else np.asarray(x_bar, dtype=float)
    u_bar = np.zeros(m) if u_bar is None else np.asarray(u_bar, dtype=float)
    c_bar = np.zeros(d) if c_bar is None else np.asarray(c_bar, dtype=float)
    return _stateless(
        {"x_hat": n, "target": d}, "u", np.hstack([-L, E]), u_bar + L @ x_bar - E @ c_bar,
        name=name,
    )  # fmt: skip
