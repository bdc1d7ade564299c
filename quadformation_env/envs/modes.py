"""The action modes: one record per mode, from which every list of modes is derived.

An action mode says what an agent's action ``a`` (``dim`` numbers in ``[-1, 1]``) means and
how the core turns it into the setpoint of the vehicle's actuator stage:

========================  ===  ==============================================================
mode                      dim  action
========================  ===  ==============================================================
``wrench``                4    collective thrust and body torques, ``[f, tau]``
``residual``              4    a correction added to the hosted expert's wrench command
``residual_velocity``     3    a correction added to the hosted expert's velocity profile
``velocity``              3    a world-frame velocity command that replaces the expert's
                               velocity profile; the expert's own thrust, attitude and
                               tilt-barrier loops track it (collision, connectivity and
                               the funnel are then the policy's to keep)
``ctbr``                  4    collective thrust and body rates through the onboard rate loop
``rotor``                 4    the four rotors' squared speeds (needs a motor model)
========================  ===  ==============================================================

To add a mode: add its record to :data:`MODES` (a new ``KIND_*`` code if its action map is
new), the branch of that code in :func:`envs.fused.advance` (and :func:`envs.fused.setpoint`
if it maps straight to a setpoint), and its tests; the core, the views, the harness and the
conformance tests read everything else from here.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..dynamics.actuators import MODE_CTBR, MODE_ROTOR, MODE_WRENCH

KIND_WRENCH = 0
KIND_RESIDUAL = 1
KIND_RESIDUAL_VELOCITY = 2
KIND_CTBR = 3
KIND_ROTOR = 4
KIND_VELOCITY = 5
"""Action-map codes of the compiled step (:func:`envs.fused.advance` branches on them)."""

DEFAULT_HOSTED_AGENT_DT = 0.02
"""Default agent step of the modes that host the expert: 50 Hz, the expert runs at the
scenario's control rate (500 Hz in the paper's scenario) inside."""


@dataclass(frozen=True)
class ActionMode:
    """One action mode.

    Attributes:
        name: The ``action_mode`` string.
        dim: Action dimension per agent.
        kind: ``KIND_*`` code of the compiled action map.
        actuator: ``dynamics.actuators.MODE_*``: what the setpoint means to the actuator
            stage (a wrench, thrust and body rates, or rotor speeds).
        hosts_expert: The core runs the expert inside (its command is in the observation's
            last 4 entries, ``obs_layout.EXPERT``).
        residual: The action is a correction on the hosted expert (the zero action flies the
            expert); the harness trains residual policies in these modes.
        safety: The :class:`~control.safety.SafetyLayer` rule that filters the action:
            ``"wrench"`` (scaled near a wall), ``"velocity"`` (a barrier condition on the
            radial component), or None (no safety layer).
        scale: The action's gain, used as ``scale * a``: action units (``residual``) or m/s per
            component (``residual_velocity``, ``velocity``); None for the modes without one.
        needs_motors: Valid only with a motor model on every vehicle.
        hover: The action that holds the nominal vehicles at hover: ``"thrust"`` (``m g``,
            zero torque or rate), ``"rotor"`` (each rotor a quarter of ``m g``) or ``"zero"``.
    """

    name: str
    dim: int
    kind: int
    actuator: int
    hosts_expert: bool = False
    residual: bool = False
    safety: str | None = None
    scale: float | None = None
    needs_motors: bool = False
    hover: str = "thrust"

    @property
    def default_agent_dt(self) -> float | None:
        """The agent step when none is given, s (None: the scenario's control step)."""
        return DEFAULT_HOSTED_AGENT_DT if self.hosts_expert else None


MODES: dict[str, ActionMode] = {
    m.name: m
    for m in (
        ActionMode("wrench", 4, KIND_WRENCH, MODE_WRENCH),
        ActionMode("residual", 4, KIND_RESIDUAL, MODE_WRENCH, hosts_expert=True, residual=True, safety="wrench",
                   scale=0.05, hover="zero"),
        ActionMode("residual_velocity", 3, KIND_RESIDUAL_VELOCITY, MODE_WRENCH, hosts_expert=True, residual=True,
                   safety="velocity", scale=0.5, hover="zero"),
        ActionMode("ctbr", 4, KIND_CTBR, MODE_CTBR),
        ActionMode("rotor", 4, KIND_ROTOR, MODE_ROTOR, needs_motors=True, hover="rotor"),
        ActionMode("velocity", 3, KIND_VELOCITY, MODE_WRENCH, hosts_expert=True, scale=3.0, hover="zero"),
    )
}
"""Every action mode by name, in the order of :data:`ACTION_MODES`."""

ACTION_MODES = tuple(MODES)
"""The valid ``action_mode`` values."""
HOSTED_MODES = tuple(k for k, m in MODES.items() if m.hosts_expert)
"""Modes in which the core hosts the expert."""
RESIDUAL_MODES = tuple(k for k, m in MODES.items() if m.residual)
"""Modes in which the action is a residual on the hosted expert (zero: the expert)."""
ACTION_KINDS = {k: m.kind for k, m in MODES.items()}
"""``action_mode`` -> ``KIND_*`` code of the compiled step."""


def action_mode(name: str) -> ActionMode:
    """The record of mode ``name``; ValueError naming the valid modes for any other value."""
    if not isinstance(name, str) or name not in MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {name!r}")
    return MODES[name]
