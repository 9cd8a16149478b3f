"""Flights over DDS of the installed executables, used by the tests and by `reach-ca demo`.

`fly_processes(FILE, ...)` flies a scenario file (one vehicle: a fleet of one) or a fleet file
(K vehicles), told apart by content (`flight_file_kind`), with the installed `sim` and, per
vehicle, an `avoider` and an `mpc`, as processes on their own ROS_DOMAIN_ID with localhost-only
discovery, talking over real DDS; the sim publishes /clock and every node runs on sim time:

  sim                  scenario FILE (one vehicle) or fleet_file FILE; publish_clock, paused until every node is up
  avoider, mpc         a scenario's one vehicle: scenario FILE, in the root namespace
  /VID/avoider_VID,    a fleet's vehicle VID: scenario FILE#VID (the member's one-vehicle scenario), in
  /VID/mpc_VID         its namespace; the names carry the id, so that the avoiders' statuses on the
                       one /diagnostics topic say whose they are

A recorder in this process (harness.recorder: `Recorder` for one vehicle, `FleetRecorder` for a
fleet) records what flows; the flight leaves a `FlightRecord` or a `FleetFlight`
(harness.records). Every wait is on an event, with a wall-clock deadline, never a fixed sleep:
the start-up (harness.ros.start_up) waits for the graph, the recorder's matched subscriptions and
every node's /clock subscription, then unpauses the sim, which steps once its /clock has matched
them all (its `start_subscribers`, set here); the flight ends when the truth reaches
the duration; what is still in flight (the last tubes and statuses) is collected by waiting for
every mpc's command and every avoider's status stamped after the end. The processes are always
stopped and reaped, the vehicles' nodes first, then the sim (harness.processes.stop_in_order).

The rest of the harness, whose names are importable from here too: harness.processes (domains,
processes, the tolerant parameters for a loaded machine), harness.ros (spinning, services, the
start-up), harness.recorder, harness.records, harness.inprocess (the three nodes in this
process, stepped deterministically).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from reach_ca.core.base.errors import InvalidInput
from reach_ca.harness.files import flight_file_kind
from reach_ca.harness.inprocess import InProcessLoop
from reach_ca.harness.processes import (TOLERANT_AVOIDER, TOLERANT_MPC, NodeProcesses, executable, reserved_domain,
                                        ros_environment, stop_in_order)
from reach_ca.harness.recorder import FleetRecorder, Recorder
from reach_ca.harness.records import FleetFlight, FlightRecord, avoider_stats, fleet_log
from reach_ca.harness.ros import (HarnessTimeout, change_lifecycle_state, get_lifecycle_state, probe_node,
                                  set_remote_parameters, spin_until, start_up)
from reach_ca.interface.contract import COMMAND_TYPES
from reach_ca.interface.stamps import stamp_to_seconds

__all__ = ["fly_processes", "flight_file_kind", "FlightVehicles", "vehicles_of",
           # the rest of the harness (see the module docstring)
           "reserved_domain", "ros_environment", "executable", "NodeProcesses", "Recorder", "FleetRecorder",
           "FlightRecord", "FleetFlight", "avoider_stats", "set_remote_parameters", "InProcessLoop", "spin_until",
           "HarnessTimeout", "change_lifecycle_state", "get_lifecycle_state", "probe_node", "start_up",
           "TOLERANT_AVOIDER", "TOLERANT_MPC"]

_NS = 1_000_000_000


@dataclass(frozen=True)
class FlightVehicles:
    """The vehicles of a flight: the file (absolute path), the fleet (core FleetScenario; None for
    a scenario file), the vehicle ids ('' for a scenario's one vehicle, whose nodes and topics
    have no prefix) and each vehicle's one-vehicle Scenario, in the same order."""

    file: str
    fleet: object
    ids: tuple
    scenarios: tuple

    def process(self, kind: str, vid: str) -> str:
        """The process (and node) name of `kind` ('avoider', 'mpc') of vehicle `vid`."""
        return f"{kind}_{vid}" if vid else kind

    def node(self, kind: str, vid: str) -> str:
        """The fully qualified node name, e.g. '/uav1/avoider_uav1' or '/avoider'."""
        return f"/{vid}/{kind}_{vid}" if vid else f"/{kind}"

    def topic(self, vid: str, name: str) -> str:
        return f"/{vid}/{name}" if vid else name

    def member(self, vid: str) -> str:
        """The `scenario` parameter of the vehicle's avoider and mpc."""
        return f"{self.file}#{vid}" if vid else self.file


def vehicles_of(file) -> FlightVehicles:
    """The FlightVehicles of a scenario file or a fleet file (flight_file_kind)."""
    path = str(Path(file).resolve())
    if flight_file_kind(path) == "scenario":
        from reach_ca.core.scenarios.scenario import load_scenario
        return FlightVehicles(path, None, ("",), (load_scenario(path),))
    from reach_ca.interface.fleet_link import fleet_of
    fleet = fleet_of(path)
    return FlightVehicles(path, fleet, tuple(fleet.ids), tuple(m.scenario for m in fleet.members))


@dataclass(frozen=True)
class _Run:
    """One flight's settings, resolved: rtf, duration and start time (s), timeouts (wall s)."""

    avoid: bool
    real_time_factor: float
    duration: float
    start_time: float
    startup_timeout: float
    flight_timeout: float
    cooperate: bool


def fly_processes(file, *, avoid: bool = True, domain_id: int, log_dir, real_time_factor: float | None = None,
                  duration: float | None = None, startup_timeout: float | None = None,
                  flight_timeout: float | None = None, avoider_params: dict | None = None,
                  mpc_params: dict | None = None, sim_params: dict | None = None, start_time: float = 1.0,
                  seed: int = -1, cooperate: bool = True, bag=None) -> FlightRecord | FleetFlight:
    """Fly `file`, a scenario file or a fleet file, with the installed executables over DDS (see
    the module docstring). real_time_factor: 1.0 for one vehicle, 0.5 for a fleet unless given;
    duration (s): the file's unless given; seed: the sim's noise seed (-1: the file's); cooperate:
    a fleet's avoiders exchange committed tubes. `bag`: a reach_ca.commands.recording.BagRecorder
    that records every topic of a one-vehicle flight from before the sim is unpaused to the end
    (closed here). Returns a FlightRecord (scenario file) or a FleetFlight (fleet file)."""
    v = vehicles_of(file)
    fleet = v.fleet is not None
    if fleet and bag is not None:
        raise InvalidInput(f"{file}: recording a bag is for one vehicle's flight, not a fleet's")
    rtf = float(real_time_factor if real_time_factor is not None else (0.5 if fleet else 1.0))
    dur = float(duration) if duration is not None else (v.fleet.duration if fleet else v.scenarios[0].simulation.duration)
    # The sim runs slower than asked when the machine cannot keep its pace; a fleet's many
    # processes allow down to a twentieth of real time before calling the flight stuck.
    default_timeout = max(3.0 / rtf, 20.0) * dur + 60.0 if fleet else 3.0 * dur / rtf + 30.0
    # Start-up includes the avoider's model-error flights (in W with the feedback for a vehicle
    # with a disturbance bound: about 20 s on an idle 2-core machine, 30 s and more when loaded).
    run = _Run(avoid, rtf, dur, float(start_time), startup_timeout or (180.0 if fleet else 120.0),
               flight_timeout if flight_timeout is not None else default_timeout, bool(cooperate))
    t_wall = time.monotonic()
    with NodeProcesses(domain_id, log_dir) as procs:
        _start_processes(procs, v, run, seed, sim_params, avoider_params, mpc_params, bag)
        try:
            record = (_fly_fleet(procs, v, run, t_wall) if fleet
                      else _fly_one(procs, v, run, t_wall, bag))
        finally:
            if bag is not None:
                bag.close()                # idempotent; a failed flight still leaves a readable bag
            codes = stop_in_order(procs)
    record.exit_codes = codes
    record.logs = {name: procs.log_tail(name, 60 if fleet else 200) for name in procs.procs}
    return record


def _start_processes(procs: NodeProcesses, v: FlightVehicles, run: _Run, seed: int, sim_params, avoider_params,
                     mpc_params, bag=None) -> None:
    """The sim (paused, and held until every node on sim time, and a bag's recorder, has its /clock
    subscription matched) and every vehicle's avoider (with run.avoid) and mpc."""
    fleet = v.fleet is not None
    listeners = len(_clock_nodes(v, run.avoid)) + (1 if bag is not None else 0)
    procs.start("sim", {("fleet_file" if fleet else "scenario"): v.file, "publish_clock": True, "paused": True,
                        "real_time_factor": run.real_time_factor, "start_time": run.start_time, "seed": int(seed),
                        "start_subscribers": listeners, **(sim_params or {})})
    # A fleet's design step lasts dt / real_time_factor of wall time: its deadline is two steps'
    # worth (at least TOLERANT_AVOIDER's), so a late design shows as plan latency, not a fallback.
    fleet_avoider = {} if not fleet else {
        "cooperate": run.cooperate, **TOLERANT_AVOIDER,
        "deadline": max(TOLERANT_AVOIDER["deadline"], 2.0 * v.scenarios[0].settings.dt / run.real_time_factor)}
    # A fleet's mpcs command at the estimate rate, as core.fleet's pilots do (and half the CPU of
    # the default 20 Hz, times K vehicles on one machine).
    fleet_mpc = {} if not fleet else {**TOLERANT_MPC, "rate": float(v.scenarios[0].simulation.rate)}
    for vid in v.ids:
        remap = ["-r", f"__ns:=/{vid}"] if vid else []
        common = {"scenario": v.member(vid), "use_sim_time": True}
        if run.avoid:
            procs.start(v.process("avoider", vid), {**common, **fleet_avoider, **(avoider_params or {})},
                        program="avoider", extra_args=remap + (["-r", f"__node:=avoider_{vid}"] if vid else []))
        procs.start(v.process("mpc", vid), {**common, "require_tube": run.avoid, **fleet_mpc, **(mpc_params or {})},
                    program="mpc", extra_args=remap + (["-r", f"__node:=mpc_{vid}"] if vid else []))


def _clock_nodes(v: FlightVehicles, avoid: bool) -> list[str]:
    """Every node of the flight that runs on the sim's /clock."""
    return [v.node(kind, vid) for vid in v.ids for kind in (("avoider", "mpc") if avoid else ("mpc",))]


def _fly_one(procs: NodeProcesses, v: FlightVehicles, run: _Run, t_wall: float, bag) -> FlightRecord:
    """One vehicle's flight, recorded by a Recorder (and `bag`)."""
    sc = v.scenarios[0]
    with probe_node(procs.domain_id, lambda ctx: Recorder(context=ctx, command_type=COMMAND_TYPES[sc.level])
                    ) as (rec, executor):
        if bag is not None:
            bag.attach(rec)
            rec.create_timer(0.5, bag.discover)       # topics that appear later

        def ready() -> bool:
            ok = (rec.matched() and rec.count_publishers("truth/ego") >= 1 and rec.count_publishers("cmd") >= 1
                  and rec.count_subscribers("cmd") >= 2)
            if bag is not None:
                bag.discover()
                ok = ok and {"/odom", "/intruders", "/cmd", "/truth/ego", "/clock"} <= bag.topics
                if run.avoid:
                    ok = ok and {"/control_set", "/control_set/shape", "/diagnostics"} <= bag.topics
            if run.avoid:
                ok = (ok and rec.shape is not None and rec.count_subscribers("odom") >= 3
                      and rec.count_subscribers("intruders") >= 2 and rec.count_subscribers("control_set") >= 2)
            return ok

        end, _ = _fly(rec, executor, procs, v, run, ready)

        def collected() -> bool:
            statuses = [d["stamp"] for d in rec.avoider_diagnostics()]
            return rec.last_cmd_stamp > end and (not run.avoid or (statuses and max(statuses) > end))

        _collect(executor, procs, collected)
        times, ego, intr, ids = rec.flight()
        keep = times <= end + 1e-9
        tubes = [(stamp_to_seconds(m.header.stamp), m) for _, m in rec.tubes]
        record = FlightRecord(v.file, run.avoid, times[keep] - run.start_time, ego[keep], intr[:, keep], ids,
                              tubes, rec.shape, rec.avoider_diagnostics(), dict(rec.odom), dict(rec.intruders),
                              time.monotonic() - t_wall, run.start_time)
        record.alerts = rec.alert_diagnostics()
    return record


def _fly_fleet(procs: NodeProcesses, v: FlightVehicles, run: _Run, t_wall: float) -> FleetFlight:
    """A fleet's flight, recorded by a FleetRecorder into the core FleetLog."""
    levels = [sc.level for sc in v.scenarios]
    with probe_node(procs.domain_id, lambda ctx: FleetRecorder(v.ids, levels, context=ctx)) as (rec, executor):
        def ready() -> bool:
            def up(vid: str) -> bool:
                def pubs(name):
                    return rec.count_publishers(v.topic(vid, name))

                def subs(name):
                    return rec.count_subscribers(v.topic(vid, name))
                return (pubs("cmd") >= 1 and subs("cmd") >= 2
                        and (not run.avoid or (pubs("control_set") >= 1 and subs("control_set") >= 1))
                        and (not (run.avoid and run.cooperate) or subs("peers/commitments") >= 1))
            return rec.matched() and all(up(vid) for vid in v.ids)

        end, t_flight = _fly(rec, executor, procs, v, run, ready)
        flight_wall = time.monotonic() - t_flight

        def collected() -> bool:
            return all(rec.last_cmd_stamp[vid] > end and (not run.avoid or (
                rec.diagnostics[vid] and rec.diagnostics[vid][-1][0] > end)) for vid in v.ids)

        _collect(executor, procs, collected)
        log = fleet_log(rec, v.fleet, run.start_time, end, run.cooperate)
        diags = {vid: [d for d in rec.diagnostics[vid] if d[0] <= end + 1e-9] for vid in v.ids}
        return FleetFlight(log, diags, dict(rec.commitments), time.monotonic() - t_wall, flight_wall,
                           run.real_time_factor, v.scenarios[0].settings.dt, run.duration)


def _fly(rec, executor, procs: NodeProcesses, v: FlightVehicles, run: _Run, ready) -> tuple[float, float]:
    """Start up (harness.ros.start_up), then fly until every vehicle's truth reaches the
    duration. Returns (the end of the flight, s on the stamps' clock; the monotonic wall time
    the sim was unpaused, s)."""
    start_up(rec, executor, ready, _clock_nodes(v, run.avoid), timeout=run.startup_timeout,
             check=procs.check_alive)
    unpaused = time.monotonic()
    end = run.start_time + run.duration
    spin_until(executor, lambda: rec.latest_truth_time >= end - 1e-9, run.flight_timeout,
               f"the flight to reach t = {run.duration:g} s", check=procs.check_alive)
    return end, unpaused


def _collect(executor, procs: NodeProcesses, collected, timeout: float = 60.0) -> None:
    """Spin until `collected()`: a command and a status stamped after the end have arrived from
    every vehicle's nodes, so everything of the flight they sent before is in (reliable, in order)."""
    spin_until(executor, collected, timeout, "every node's first command and status after the end of the flight",
               check=procs.check_alive)
