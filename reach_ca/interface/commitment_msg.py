"""A committed tube (core.commitment.Commitment) as a std_msgs/Float64MultiArray, and back.

The contract (docs/ros.md, "The commitment message"): `data` holds every number of the
commitment, float64, in named segments; `layout.dim` lists the segments in order, each one
`MultiArrayDimension(label, size, stride)`:

- a numeric segment: label = its name (FIELDS), size = how many numbers it holds, stride = its
  offset in `data` (the segments tile `data` without gaps, in FIELDS order, data_offset 0);
  matrices are row-major with the shape the model's dimensions give (n states, m inputs, p
  positions, N steps);
- a text segment: label = "name=value", size 0, stride 0 (TEXT: the format tag, the vehicle id,
  the model's name, state and input names).

A standard type (no message package to build or install): any ROS 2 tool can record, echo and
replay it, and a float64 carries every core number exactly, so `commitment_to_msg` then
`msg_to_commitment` gives back the same numbers bit for bit. Integers (sequence, nodes, position
indices) and flags travel as float64 and must be whole (and 0/1) on the way back.

A message that does not follow the contract is refused with `Rejected(reason, detail)`, the
detail saying what was wrong and what was expected; it never reaches the core.
"""

from __future__ import annotations

import math

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from reach_ca.core.online.commitment import Commitment
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.interface.validation import COMMITMENT_REASONS, Rejected

__all__ = ["FORMAT", "TEXT", "FIELDS", "COMMITMENT_REASONS", "commitment_to_msg", "msg_to_commitment"]

FORMAT = "reach_ca/commitment/1"
TEXT = ("format", "vehicle_id", "model.name", "model.state_names", "model.input_names")
# name -> its shape in terms of n (states), m (inputs), p (positions), N (steps); () is a scalar.
FIELDS = (
    ("sequence", ()), ("start", ()), ("sent", ()), ("renewed", ()), ("allowance", ()), ("model_error", ()),
    ("nodes", ()), ("dt", ()),
    ("model.A", ("n", "n")), ("model.B", ("n", "m")), ("model.C", ("p", "n")),
    ("initial.center", ("n",)), ("initial.shape", ("n", "n")),
    ("controls.centers", ("N", "m")), ("controls.alpha", ("N",)), ("controls.shape", ("m", "m")),
    ("bound.center", ("m",)), ("bound.shape", ("m", "m")),
)


def _names(text: str) -> tuple:
    return tuple(text.split(",")) if text else ()


def commitment_to_msg(c: Commitment) -> Float64MultiArray:
    """The commitment as the message of the module docstring (InvalidInput on a commitment whose
    text fields cannot be carried: a ',' in a name, an empty vehicle id)."""
    model = c.tube.model
    text = {"format": FORMAT, "vehicle_id": c.vehicle_id, "model.name": model.name,
            "model.state_names": ",".join(model.state_names), "model.input_names": ",".join(model.input_names)}
    if not c.vehicle_id:
        raise InvalidInput("commitment_to_msg: expected a non-empty vehicle id")
    for key, names in (("model.state_names", model.state_names), ("model.input_names", model.input_names)):
        if any("," in s or not s for s in names):
            raise InvalidInput(f"commitment_to_msg: {key} {names}: names must be non-empty and without ','")
    controls = c.tube.controls
    values = {
        "sequence": c.sequence, "start": c.start, "sent": c.sent, "renewed": 1.0 if c.renewed else 0.0,
        "allowance": c.allowance, "model_error": c.model_error, "nodes": c.tube.nodes, "dt": controls.dt,
        "model.A": model.A, "model.B": model.B, "model.C": model.C,
        "initial.center": c.tube.initial.center, "initial.shape": c.tube.initial.shape,
        "controls.centers": controls.centers, "controls.alpha": controls.alpha, "controls.shape": controls.shape,
        "bound.center": c.bound.center, "bound.shape": c.bound.shape,
    }
    msg = Float64MultiArray()
    dims = [MultiArrayDimension(label=f"{k}={text[k]}", size=0, stride=0) for k in TEXT]
    chunks, offset = [], 0
    for name, _ in FIELDS:
        flat = np.asarray(values[name], dtype=float).reshape(-1)
        dims.append(MultiArrayDimension(label=name, size=flat.size, stride=offset))
        chunks.append(flat)
        offset += flat.size
    msg.layout.dim = dims
    msg.layout.data_offset = 0
    msg.data = np.concatenate(chunks).tolist()
    return msg


def msg_to_commitment(msg: Float64MultiArray) -> Commitment:
    """The message back to the Commitment; Rejected (validation.COMMITMENT_REASONS, or non_finite)
    with what was wrong."""
    dims = list(msg.layout.dim)
    data = np.asarray(msg.data, dtype=float)
    if len(dims) != len(TEXT) + len(FIELDS):
        raise Rejected("commitment_layout", f"{len(dims)} layout segments; expected {len(TEXT)} text segments "
                                            f"({', '.join(TEXT)}) then {len(FIELDS)} numeric ones")
    if msg.layout.data_offset != 0:
        raise Rejected("commitment_layout", f"data_offset {msg.layout.data_offset}; expected 0")
    text = _text_segments(dims)
    flat = _numeric_segments(dims[len(TEXT):], data)
    arrays = _shaped(flat)
    return _commitment(text, arrays, _position(arrays["model.C"]))


def _text_segments(dims: list) -> dict:
    """The text segments ('key=value' labels of size and stride 0), in TEXT's order."""
    text = {}
    for key, d in zip(TEXT, dims):
        name, sep, value = d.label.partition("=")
        if name != key or not sep or d.size or d.stride:
            raise Rejected("commitment_layout", f"segment {d.label!r} (size {d.size}, stride {d.stride}); expected "
                                                f"'{key}=...' with size 0 and stride 0")
        text[key] = value
    if text["format"] != FORMAT:
        raise Rejected("commitment_format", f"format {text['format']!r}; expected {FORMAT!r}")
    if not text["vehicle_id"]:
        raise Rejected("commitment_layout", "vehicle_id is empty; expected the sender's id")
    return text


def _numeric_segments(dims: list, data: np.ndarray) -> dict:
    """name -> the flat numbers of each numeric segment; they tile `data` in FIELDS' order and are finite."""
    flat, offset = {}, 0
    for (name, _), d in zip(FIELDS, dims):
        if d.label != name:
            raise Rejected("commitment_layout", f"segment {d.label!r} where {name!r} was expected (order: "
                                                f"{', '.join(n for n, _ in FIELDS)})")
        if d.stride != offset:
            raise Rejected("commitment_layout", f"segment {name!r} at offset {d.stride}; expected {offset} (the "
                                                "segments tile data in order)")
        if offset + d.size > data.size:
            raise Rejected("commitment_layout", f"segment {name!r} ends at {offset + d.size} but data holds "
                                                f"{data.size} numbers; expected data to hold every segment")
        flat[name] = data[offset:offset + d.size]
        offset += d.size
    if offset != data.size:
        raise Rejected("commitment_layout", f"the segments hold {offset} numbers, data {data.size}; expected equal")
    if not np.all(np.isfinite(data)):
        bad = next(n for n, v in flat.items() if not np.all(np.isfinite(v)))
        raise Rejected("non_finite", f"segment {bad!r} has non-finite numbers; expected finite numbers")
    return flat


def _shaped(flat: dict) -> dict:
    """Each segment in its shape (FIELDS, with n, m, p, N from _dimensions; a scalar as a float),
    the integers checked."""
    sizes = _dimensions(flat)
    arrays = {}
    for name, shape in FIELDS:
        want = tuple(sizes[s] for s in shape)
        if flat[name].size != math.prod(want):
            raise Rejected("commitment_layout", f"segment {name!r} holds {flat[name].size} numbers; expected "
                                                f"{' x '.join(f'{s} ({sizes[s]})' for s in shape) or 'one'} "
                                                f"= {math.prod(want)}")
        arrays[name] = flat[name].reshape(want) if shape else float(flat[name][0])
    return arrays


def _commitment(text: dict, arrays: dict, position) -> Commitment:
    """The Commitment of the checked segments; Rejected naming the part the core refused."""
    for name in ("sequence", "nodes"):
        if arrays[name] != round(arrays[name]) or arrays[name] < (0 if name == "sequence" else 1):
            raise Rejected("commitment_integer", f"{name} = {arrays[name]!r}; expected a whole number >= "
                                                 f"{0 if name == 'sequence' else 1}")
    if arrays["renewed"] not in (0.0, 1.0):
        raise Rejected("commitment_integer", f"renewed = {arrays['renewed']!r}; expected 0 or 1")
    what = "model"
    try:
        model = LinearModel(arrays["model.A"], arrays["model.B"], _names(text["model.state_names"]),
                            _names(text["model.input_names"]), position, text["model.name"])
        what = "controls"
        controls = ControlTube(arrays["dt"], arrays["controls.centers"], arrays["controls.alpha"],
                               arrays["controls.shape"])
        what = "initial"
        initial = Ellipsoid(arrays["initial.center"], arrays["initial.shape"])
        what = "bound"
        bound = Ellipsoid(arrays["bound.center"], arrays["bound.shape"])
        what = "tube"
        tube = ReachTube(model, initial, controls, int(arrays["nodes"]))
        what = "commitment"
        return Commitment(text["vehicle_id"], int(arrays["sequence"]), arrays["start"], tube, bound,
                          arrays["renewed"] == 1.0, arrays["allowance"], arrays["model_error"], arrays["sent"])
    except InvalidInput as exc:
        raise Rejected("commitment_invalid", f"{what}: {exc}") from exc


def _dimensions(flat: dict) -> dict:
    """n, m, p, N from the segments that fix them (A: n^2, B: n m, C: p n, alpha: N)."""
    n = math.isqrt(flat["model.A"].size)
    if n < 1 or n * n != flat["model.A"].size:
        raise Rejected("commitment_layout", f"model.A holds {flat['model.A'].size} numbers; expected n x n")
    m, rest = divmod(flat["model.B"].size, n)
    p, rest_c = divmod(flat["model.C"].size, n)
    if rest or rest_c or m < 1 or p < 1:
        raise Rejected("commitment_layout", f"model.B holds {flat['model.B'].size}, model.C "
                                            f"{flat['model.C'].size} numbers; expected n x m and p x n (n = {n})")
    steps = flat["controls.alpha"].size
    if steps < 1:
        raise Rejected("commitment_layout", "controls.alpha is empty; expected one alpha per step (N >= 1)")
    return {"n": n, "m": m, "p": p, "N": steps}


def _position(C: np.ndarray) -> tuple:
    """The position indices of a selector C (each row one 1, the rest 0)."""
    ones = np.argmax(C, axis=1)
    expected = np.zeros_like(C)
    expected[np.arange(C.shape[0]), ones] = 1.0
    if not np.array_equal(C, expected):
        raise Rejected("commitment_integer", f"model.C {C.tolist()}; expected rows that select one state each "
                                             "(one 1, the rest 0)")
    return tuple(int(i) for i in ones)
