"""An independent plant: the ego flown on rotorpy's multirotor instead of the package's airframe.

rotorpy (an optional extra, `pip install rotorpy`; `reach_ca[rotorpy]`) simulates a multirotor
with rotor aerodynamics (rotor drag, induced inflow, translational lift, parasitic drag), motor
dynamics and its own attitude controller, none of it written by this package. A scenario asks for
it with `plant: rotorpy` in its `simulation` section (and `rotorpy_vehicle`, one of
ROTORPY_VEHICLES, default the 0.5 kg AscTec Hummingbird). The ego's vehicle file should then
describe that vehicle as a user would write it from rotorpy's data (config/vehicles/
rotorpy_hummingbird.yaml): the avoider designs with the file's linear model, the truth flies
rotorpy's physics.

Commands at the vehicle's input level become rotorpy's: `attitude` and `acceleration` the
collective thrust and the attitude setpoint the package's flight controller would track
(core.dynamics.airframe.attitude_setpoint, the yaw held), flown with rotorpy's `cmd_ctatt`
(its attitude PD and motor mixing); `torque` the thrust m g + dF and the body moments
(`cmd_ctbm`). The plant keeps rotorpy's state as the truth and returns it in the airframe's
layout (19,): position, velocity, R row-major, body rates, thrust (the rotors' sum), so the rest
of the World reads it unchanged.
"""

from __future__ import annotations

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics import airframe
from reach_ca.core.dynamics.models import Vehicle

__all__ = ["PLANTS", "ROTORPY_VEHICLES", "RotorpyPlant", "rotorpy_available", "make_plant"]

PLANTS = ("airframe", "rotorpy")
ROTORPY_VEHICLES = ("hummingbird", "crazyflie")


def rotorpy_available() -> bool:
    """Whether rotorpy imports here."""
    try:
        import rotorpy.vehicles.multirotor  # noqa: F401
    except ImportError:
        return False
    return True


def _params(name: str) -> dict:
    if name == "hummingbird":
        from rotorpy.vehicles.hummingbird_params import quad_params
    elif name == "crazyflie":
        from rotorpy.vehicles.crazyflie_params import quad_params
    else:
        raise InvalidInput(f"rotorpy_vehicle: expected one of {ROTORPY_VEHICLES}, got {name!r}")
    return dict(quad_params)


class RotorpyPlant:
    """rotorpy's Multirotor as the ego's truth (the module docstring). `state` is rotorpy's
    state dict (x, v, q as [x, y, z, w], w body rates, wind, rotor_speeds)."""

    def __init__(self, vehicle: Vehicle, position, velocity, yaw: float, wind, name: str = "hummingbird"):
        try:
            from rotorpy.vehicles.multirotor import Multirotor
            from scipy.spatial.transform import Rotation
        except ImportError as exc:
            raise InvalidInput(f"plant rotorpy: rotorpy is not installed ({exc}); pip install rotorpy "
                               "(or the package's rotorpy extra)") from exc
        self.vehicle, self._rotation = vehicle, Rotation
        self.params = _params(name)
        x0 = airframe.initial_state(vehicle, position, velocity, yaw, wind)
        k_eta, n = self.params["k_eta"], self.params["num_rotors"]
        hover = np.sqrt(max(x0[airframe.STATE_DIM], 0.0) / (n * k_eta))
        self.state = {"x": np.array(x0[0:3]), "v": np.array(x0[3:6]),
                      "q": Rotation.from_matrix(x0[6:15].reshape(3, 3)).as_quat(), "w": np.zeros(3),
                      "wind": np.asarray(wind, dtype=float).copy(), "rotor_speeds": np.full(n, hover)}
        level = vehicle.input_level
        self.abstraction = "cmd_ctbm" if level == "torque" else "cmd_ctatt"
        self.multirotor = Multirotor(self.params, self.state, control_abstraction=self.abstraction)

    def vector(self) -> np.ndarray:
        """The state in the airframe's layout (19,)."""
        s = self.state
        rot = self._rotation.from_quat(s["q"]).as_matrix()
        thrust = self.params["k_eta"] * float(np.sum(np.asarray(s["rotor_speeds"]) ** 2))
        return np.concatenate([s["x"], s["v"], rot.ravel(), s["w"], [thrust]])

    def step(self, command, dt: float, yaw_hold: float, wind) -> np.ndarray:
        """Fly `command` (3,) at the vehicle's input level held for dt (s) in `wind` (3,) m/s;
        the new state in the airframe's layout (19,)."""
        u = np.asarray(command, dtype=float)
        if self.abstraction == "cmd_ctbm":
            control = {"cmd_thrust": self.vehicle.hover_thrust + u[0], "cmd_moment": np.array([u[1], u[2], 0.0])}
        else:
            thrust, r_sp = airframe.attitude_setpoint(self.vehicle, u, yaw_hold)
            control = {"cmd_thrust": float(thrust), "cmd_q": self._rotation.from_matrix(r_sp).as_quat()}
        self.state["wind"] = np.asarray(wind, dtype=float).copy()
        self.state = self.multirotor.step(self.state, control, dt)
        return self.vector()


def make_plant(plant: str, vehicle: Vehicle, position, velocity, yaw: float, wind, name: str = "hummingbird"):
    """The plant a scenario's simulation asks for: None for the package's airframe, else a
    RotorpyPlant (InvalidInput for an unknown plant or without rotorpy)."""
    if plant not in PLANTS:
        raise InvalidInput(f"simulation.plant: expected one of {PLANTS}, got {plant!r}")
    if plant == "airframe":
        return None
    return RotorpyPlant(vehicle, position, velocity, yaw, wind, name)
