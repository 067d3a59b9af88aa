"""The shared vehicle model as the mock steps it: without a numpy state per sub-step.

The mock advances ``coaa_offboard.sim.vehicle.VehicleModel`` in 5 ms sub-steps (200 a
second) and reads a few floats after each: the land detector, the attitude filter and the
position messages. ``VehicleModel.step`` returns a ``VehicleState`` built from three new
numpy arrays, which cost about as much as the sub-step's own arithmetic (measured 13 us a
call against 8.5 us without it), and reading numpy scalars back is slower than floats.

:class:`MockVehicle` runs the *same* ``VehicleModel.step`` (it is a subclass and calls it),
only with the state it would return skipped, and reads the model's plain-float fields.
``tests/mock/test_mock_truth.py`` steps it and a plain ``VehicleModel`` side by side with
random setpoints, arming and braking and checks that they agree, so a change of the model
that this module does not follow fails there.
"""

from __future__ import annotations

from coaa_offboard.sim.vehicle import Setpoint, VehicleModel, VehicleState


class MockVehicle(VehicleModel):
    """``VehicleModel`` with :meth:`advance` (``step`` without building the state) and
    plain-float views of the truth. ``state`` is unchanged outside :meth:`advance`."""

    _skip_state = False

    @property
    def state(self) -> VehicleState:
        # ``step`` ends with ``return self.state``; inside ``advance`` that is skipped.
        if self._skip_state:
            return None  # type: ignore[return-value]
        return VehicleModel.state.fget(self)  # type: ignore[attr-defined, no-any-return]

    def advance(self, setpoint: Setpoint, dt_s: float) -> None:
        """``VehicleModel.step(setpoint, dt_s)``, without building the returned state."""
        self._skip_state = True
        try:
            VehicleModel.step(self, setpoint, dt_s)
        finally:
            self._skip_state = False

    # The lists are the model's own: read them, do not keep or change them.
    @property
    def position_ned_m(self) -> list[float]:
        """NED position [m] (the model's list)."""
        return self._p

    @property
    def velocity_ned_m_s(self) -> list[float]:
        """NED velocity [m/s] (the model's list)."""
        return self._v

    @property
    def acceleration_ned_m_s2(self) -> list[float]:
        """NED acceleration of the last sub-step [m/s^2] (the model's list)."""
        return self._a

    @property
    def yaw_rad(self) -> float:
        """Heading [rad]."""
        return self._yaw
