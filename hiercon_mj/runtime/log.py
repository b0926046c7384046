"""Run directories and the run log: MCAP, JSON messages with JSON schemas, zstd chunks.

Why MCAP: it is the standard container of robotics logs (Foxglove Studio, ``mcap`` CLI, ROS 2 bags all
open it), it is append-only and chunked (an interrupted run keeps every chunk written so far), and with
JSON messages + JSON schemas the log needs no generated code to read in any language.

Run directory
=============
One run writes one directory::

    RUN_DIR/
      config.toml      the resolved experiment (every default filled in; the CLI's choices are in its [run])
      log.mcap         the time-series log (this module); written incrementally, readable when truncated
      summary.json     verdicts and metrics (:mod:`hiercon_mj.runtime.summary`); ``"interrupted": true``
                       when the run was stopped by Ctrl-C (``"verdict": "error"`` after an exception)
      report.md        a short human-readable report with the figures embedded
      figures/         trajectory.png, tracking_error.png, solve_times.png (matplotlib)

Log format (``log.mcap``)
=========================
* Message encoding ``json`` (UTF-8 JSON objects), schema encoding ``jsonschema`` (one schema per topic
  kind, named ``hiercon.<Kind>``, e.g. ``hiercon.Pose``).
* ``log_time`` = ``publish_time`` = **driver time** in integer nanoseconds (simulated time for simulators,
  seconds since reset for the lab). Every message also carries ``"t"`` = the same time in seconds (float).
* Non-finite floats are written as ``null`` (JSON has no NaN); the reader turns ``null`` back into NaN
  in numeric arrays.
* Chunks are zstd-compressed, at most ~256 KiB, and the writer flushes a chunk to disk at least every
  ``flush_period_s`` (default 1 s) of wall time, so a killed process loses at most that much (the chunks
  are compressed and written on a worker thread; a flush waits for it). On a normal
  end, Ctrl-C or an exception the runtime closes the file properly (summary section + footer).

Topics (``{robot}`` is a robot name, as in ``/run/info``'s ``robots``; units: m, rad, s, m/s)::

    /run/info                    once at t = 0: experiment, robots, driver (class name), mode, seed,
                                 mid_state, periods {physics, observation, estimator, tracker, mpc,
                                 command, ...}, cells [{name, vertices [[x, y]...], label}], start_poses
                                 {robot: [x, y, θ]}, formula, wheel_base, delta, horizon, truth (bool),
                                 config_toml (the resolved experiment text)
    /robot/{robot}/pose_true     {t, x, y, theta}             driver ground truth (sim/ideal only)
    /robot/{robot}/pose_observed {t, valid, x, y, theta, pose_time, odom_x, odom_y, odom_theta,
                                  wheel_left, wheel_right}    what the driver reported (mocap-like pose,
                                                              null while invalid; odometry; wheel speeds)
    /robot/{robot}/estimate      {t, x, y, theta, v, omega}   the estimator's output (what control uses)
    /robot/{robot}/wheels        {t, left, right}             wheel speed command sent to the driver
                                                              (the last one: zeros, the safe stop)
    /robot/{robot}/unicycle      {t, v, omega, a, alpha, singular}   tracker output before the wheel map
    /robot/{robot}/reference     {t, px, py, vx, vy, ax, ay}  the tracker's reference (interpolated
                                                              mid-level trajectory; go-to-point target
                                                              in hardware mode, with v = a = 0)
    /robot/{robot}/mpc           {t, success, solve_time_s, transition [ci, cj], n, cost, reason,
                                  state [4], states [[4]...(N+1)], inputs [[2]...(N)]}   one per solve
                                  (every T; a failed solve is followed by the replan's solve at the same t);
                                  ``state`` is the mid-level state (px, py, vx, vy) the MPC started from;
                                  ``states``/``inputs`` are empty lists when ``success`` is false
    /robot/{robot}/cell          {t, previous, cell, commanded}   the plant's cell changed (true pose
                                                              where the driver has it, else the estimate);
                                                              ``commanded`` = the plan allowed this cell
    /plan                        {t, event, reason, success, start_cells, automaton_states,
                                  robots {robot: {prefix, suffix}}, team_prefix, team_suffix, cost, error}
                                  ``event`` is "initial" or "replan"; on failure success = false + error
    /plan/step                   {t, index, phase, lap, targets {robot: [ci, cj]}}   the team advanced
                                                              to plan step ``index`` (event time)
    /contracts                   {t, contract, robot, event, margin, detail}   contract events:
                                  live, as they happen (robot set): "violation" of P1 (first per robot:
                                  the plant left the δ-tube around T_T(x_m)), P2 (an infeasible MPC), P3
                                  (the plant entered an uncommanded cell); and at the end (robot null),
                                  per contract/assumption (P1, P2, P3, A1.reference, A1.actuation,
                                  A2.transitions, A2.start) "violation" at its first violation and
                                  "verdict" / "violated" at the run's end — these come from the end-of-run
                                  monitors (evaluated over the whole recorded signal), so they are the
                                  last messages in the file and their log_time is the event's time
    /status                      {t, event, wall_s, rtf, lap, step, verdict, message}   periodic status
                                                              ("progress") and the final "end" message

Beside these, ``/foxglove/...`` topics (when ``run.foxglove`` is on) carry the same run in Foxglove's
well-known schemas for its 3-D panel (:mod:`hiercon_mj.runtime.foxglove`); :func:`read_run` skips them.

Rates: the three pose topics (pose_true, pose_observed, estimate) are written every ``run.pose_log_period``
(default: the tracker period, 20 Hz in the thesis scenarios); wheels, unicycle and reference every tracker
period; mpc every T; cell, /plan, /plan/step and /contracts when they happen; /status every
``run.status_period`` wall seconds and once at the end (``event = "end"``, with the verdict).

Replaying commands: ``/robot/{robot}/wheels`` holds every wheel command exactly as it was sent to
:meth:`Driver.command` (at its time ``t``; it holds until the next one), so a recorded run can be replayed
open-loop on another driver from the log alone.

Reading: :func:`read_run` gives a :class:`RunLog` whose :meth:`RunLog.topic` returns a :class:`Topic`:
numpy arrays per field (``topic["x"]``, ``topic.t``), plus the raw messages. It tolerates a truncated file
(a run killed mid-chunk): every complete chunk is read and ``RunLog.truncated`` is ``True``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding

from hiercon_mj.config import toml_dumps  # noqa: F401 - re-exported (callers of runtime.log.toml_dumps)
from hiercon_mj.errors import ConfigError
from hiercon_mj.runtime.mcap_writer import McapWriter

LOG_NAME = "log.mcap"
CONFIG_NAME = "config.toml"
SUMMARY_NAME = "summary.json"
REPORT_NAME = "report.md"
FIGURES_DIR = "figures"
#: Topics under this prefix carry other tools' schemas (Foxglove's, :mod:`hiercon_mj.runtime.foxglove`);
#: :func:`read_run` skips them (read them with any MCAP reader).
FOREIGN_PREFIX = "/foxglove/"

_NUM = {"type": ["number", "null"]}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}
_STR = {"type": "string"}
_STR_NULL = {"type": ["string", "null"]}
_ANY: dict[str, Any] = {}


def _obj(title: str, props: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {"t": {"type": "number", "description": "driver time [s]"}, **props},
        "required": ["t"],
    }


#: JSON schema per topic kind (the last path component of per-robot topics; the full name otherwise).
SCHEMAS: dict[str, dict[str, Any]] = {
    "/run/info": _obj("hiercon.RunInfo", {"experiment": _STR, "robots": {"type": "array", "items": _STR}}),
    "pose_true": _obj("hiercon.Pose", {"x": _NUM, "y": _NUM, "theta": _NUM}),
    "pose_observed": _obj(
        "hiercon.ObservedPose",
        {
            "valid": _BOOL, "x": _NUM, "y": _NUM, "theta": _NUM, "pose_time": _NUM,
            "odom_x": _NUM, "odom_y": _NUM, "odom_theta": _NUM, "wheel_left": _NUM, "wheel_right": _NUM,
        },
    ),
    "estimate": _obj("hiercon.Estimate", {"x": _NUM, "y": _NUM, "theta": _NUM, "v": _NUM, "omega": _NUM}),
    "wheels": _obj("hiercon.WheelSpeeds", {"left": _NUM, "right": _NUM}),
    "unicycle": _obj(
        "hiercon.UnicycleCommand", {"v": _NUM, "omega": _NUM, "a": _NUM, "alpha": _NUM, "singular": _BOOL}
    ),
    "reference": _obj(
        "hiercon.Reference", {"px": _NUM, "py": _NUM, "vx": _NUM, "vy": _NUM, "ax": _NUM, "ay": _NUM}
    ),
    "mpc": _obj(
        "hiercon.MpcResult",
        {
            "success": _BOOL, "solve_time_s": _NUM, "transition": {"type": "array", "items": _STR}, "n": _INT,
            "cost": _NUM, "reason": _STR, "state": {"type": "array", "items": _NUM},
            "states": {"type": "array", "items": {"type": "array", "items": _NUM}},
            "inputs": {"type": "array", "items": {"type": "array", "items": _NUM}},
        },
    ),
    "cell": _obj("hiercon.CellChange", {"previous": _STR_NULL, "cell": _STR_NULL, "commanded": _BOOL}),
    "/plan": _obj(
        "hiercon.PlanEvent",
        {
            "event": _STR, "reason": _STR, "success": _BOOL, "start_cells": {"type": "array", "items": _STR},
            "automaton_states": {"type": ["array", "null"]}, "robots": {"type": "object"},
            "team_prefix": {"type": "array"}, "team_suffix": {"type": "array"}, "cost": _NUM, "error": _STR_NULL,
        },
    ),
    "/plan/step": _obj(
        "hiercon.PlanStep", {"index": _INT, "phase": _STR, "lap": _INT, "targets": {"type": "object"}}
    ),
    "/contracts": _obj(
        "hiercon.ContractEvent",
        {"contract": _STR, "robot": _STR_NULL, "event": _STR, "margin": _NUM, "detail": _STR},
    ),
    "/status": _obj(
        "hiercon.Status",
        {"event": _STR, "wall_s": _NUM, "rtf": _NUM, "lap": _INT, "step": _INT, "verdict": _STR_NULL,
         "message": _STR_NULL},
    ),
}

#: Per-robot topic kinds (``/robot/{robot}/{kind}``).
ROBOT_KINDS: tuple[str, ...] = (
    "pose_true", "pose_observed", "estimate", "wheels", "unicycle", "reference", "mpc", "cell",
)


def robot_topic(robot: str, kind: str) -> str:
    """The topic name of ``kind`` for ``robot`` (``/robot/elisa1/pose_true``)."""
    if kind not in ROBOT_KINDS:
        raise ValueError(f"unknown robot topic kind {kind!r}; known: {', '.join(ROBOT_KINDS)}")
    return f"/robot/{robot}/{kind}"


def _schema_key(topic: str) -> str:
    if topic.startswith("/robot/"):
        parts = topic.split("/")
        if len(parts) == 4 and parts[3] in ROBOT_KINDS:
            return parts[3]
    if topic in SCHEMAS:
        return topic
    raise ValueError(f"unknown log topic {topic!r} (see hiercon_mj.runtime.log for the topic list)")


def _clean(value: Any) -> Any:
    """JSON-safe form: numpy → Python, non-finite floats → None, tuples → lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            return _clean(value.tolist())
        return value.tolist()
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        seq = sorted(value) if isinstance(value, set | frozenset) else value
        return [_clean(v) for v in seq]
    return str(value)


_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _orjson_default(value: Any) -> Any:
    """What orjson does not encode itself: sets (sorted), other numpy values, anything else as str."""
    if isinstance(value, set | frozenset):
        return sorted(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _encode(t: float, message: Mapping[str, Any]) -> bytes:
    """UTF-8 JSON of ``{"t": t, **message}`` (orjson: numpy scalars and arrays natively, non-finite floats
    as ``null``); anything orjson refuses (a non-contiguous array, a huge int) goes through :func:`_clean`
    and :func:`json.dumps`."""
    msg = {"t": float(t), **message}
    try:
        return orjson.dumps(msg, default=_orjson_default, option=_ORJSON_OPTS)
    except (TypeError, orjson.JSONEncodeError):
        return json.dumps(_clean(msg), separators=(",", ":"), allow_nan=False).encode()


class RunLogWriter:
    """Incremental MCAP writer of one run's log (see the module docstring for topics and format).

    Args:
        path: the ``.mcap`` file to create (its parent directory must exist).
        flush_period_s: longest wall time [s] between chunk flushes to disk.
        chunk_size: chunk size [bytes] at which a chunk is compressed and written.
        threaded: compress and write the chunks on a worker thread (:class:`~hiercon_mj.runtime.mcap_writer.McapWriter`;
            zstd releases the GIL), so the loop only encodes and appends; :meth:`close` waits for it.

    Use as a context manager or call :meth:`close` (idempotent); after close, writes raise ``ValueError``.
    """

    def __init__(self, path: str | Path, *, flush_period_s: float = 1.0, chunk_size: int = 256 * 1024,
                 threaded: bool = True) -> None:
        if not flush_period_s > 0:
            raise ValueError(f"`flush_period_s` must be positive, got {flush_period_s!r}")
        self.path = Path(path)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = McapWriter(self._file, chunk_size=chunk_size, library="hiercon_mj", threaded=threaded)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._robot_channels: dict[tuple[str, str], int] = {}
        self._flush_period = float(flush_period_s)
        self._last_flush = time.monotonic()
        self._closed = False
        self.message_count = 0

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        key = _schema_key(topic)
        sid = self._schemas.get(key)
        if sid is None:
            schema = SCHEMAS[key]
            sid = self._writer.register_schema(schema["title"], json.dumps(schema).encode(),
                                               SchemaEncoding.JSONSchema)
            self._schemas[key] = sid
        cid = self._writer.register_channel(topic, sid, MessageEncoding.JSON)
        self._channels[topic] = cid
        self._seq[cid] = 0
        return cid

    def write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        """Append one message on ``topic`` at driver time ``t`` [s]; ``message`` gets ``"t"`` added.

        Raises:
            ValueError: an unknown topic, or the writer is closed.
        """
        if self._closed:
            raise ValueError(f"run log {str(self.path)!r} is closed")
        self._append(self._channel(topic), t, _encode(t, message))

    def write_encoded(self, topic: str, t: float, data: bytes, *, schema_name: str, schema: bytes) -> None:
        """Append a ready-encoded JSON message on a topic outside this module's list, with its own schema.

        For other consumers' schemas beside the project's topics (Foxglove's well-known schemas:
        :mod:`hiercon_mj.runtime.foxglove`). The first message on ``topic`` registers its channel with the
        JSON schema ``schema`` (bytes) named ``schema_name`` (registered once per name). ``t`` [s] is the
        log/publish time; ``data`` is written as given (it need not carry ``"t"``).

        Raises:
            ValueError: ``topic`` does not start with :data:`FOREIGN_PREFIX`, or the writer is closed.
        """
        if self._closed:
            raise ValueError(f"run log {str(self.path)!r} is closed")
        cid = self._channels.get(topic)
        if cid is None:
            if not topic.startswith(FOREIGN_PREFIX):
                raise ValueError(f"topic {topic!r} with a foreign schema must start with {FOREIGN_PREFIX!r}")
            key = "schema:" + schema_name
            sid = self._schemas.get(key)
            if sid is None:
                sid = self._writer.register_schema(schema_name, schema, SchemaEncoding.JSONSchema)
                self._schemas[key] = sid
            cid = self._writer.register_channel(topic, sid, MessageEncoding.JSON)
            self._channels[topic] = cid
            self._seq[cid] = 0
        self._append(cid, t, data)

    def _append(self, cid: int, t: float, data: bytes) -> None:
        """One MCAP message on channel ``cid`` at ``t`` [s] (log and publish time), flushed on schedule."""
        seq = self._seq[cid] = self._seq[cid] + 1
        self._writer.add_message(cid, round(float(t) * 1e9), data, seq)
        self.message_count += 1
        if time.monotonic() - self._last_flush >= self._flush_period:
            self.flush()

    def write_robot(self, robot: str, kind: str, t: float, message: Mapping[str, Any]) -> None:
        """:meth:`write` on ``/robot/{robot}/{kind}``."""
        if self._closed:
            raise ValueError(f"run log {str(self.path)!r} is closed")
        self._append(self._robot_channel(robot, kind), t, _encode(t, message))

    def _robot_channel(self, robot: str, kind: str) -> int:
        """The channel of ``/robot/{robot}/{kind}`` (registered on first use)."""
        cid = self._robot_channels.get((robot, kind))
        if cid is None:
            cid = self._robot_channels[(robot, kind)] = self._channel(robot_topic(robot, kind))
        return cid

    def write_robots(self, t: float, messages: Iterable[tuple[str, str, Mapping[str, Any]]]) -> None:
        """:meth:`write_robot` for each ``(robot, kind, message)`` at one driver time ``t`` [s]: the same
        messages, with one closed check, one log time and one flush check for all (a tick's pose messages)."""
        if self._closed:
            raise ValueError(f"run log {str(self.path)!r} is closed")
        t = float(t)
        log_time = round(t * 1e9)
        seqs, add, channel = self._seq, self._writer.add_message, self._robot_channel
        for robot, kind, message in messages:
            cid = channel(robot, kind)
            seq = seqs[cid] = seqs[cid] + 1
            add(cid, log_time, _encode(t, message), seq)
            self.message_count += 1
        if time.monotonic() - self._last_flush >= self._flush_period:
            self.flush()

    def flush(self) -> None:
        """Write the open chunk to disk now (the file stays readable up to here if the process dies)."""
        if not self._closed:
            self._writer.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the file (summary section, footer) and close it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- reading -----------------------------------------------------------------------------------------


def _to_array(values: list[Any]) -> np.ndarray:
    """Stack one field's values: numbers (None → NaN) → float; bools → bool; equal-shape lists → nd."""
    if not values:
        return np.zeros(0)
    if all(isinstance(v, bool) for v in values):
        return np.asarray(values, dtype=bool)
    if all(v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values):
        if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            return np.asarray(values, dtype=np.int64)
        return np.asarray([np.nan if v is None else v for v in values], dtype=float)
    if all(isinstance(v, list) for v in values):
        try:
            arr = np.asarray([[np.nan if x is None else x for x in v] if v and not isinstance(v[0], list)
                              else v for v in values], dtype=float)
            if arr.dtype != object:
                return arr
        except (ValueError, TypeError):
            pass
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):
        out[i] = v
    return out


@dataclasses.dataclass
class Topic:
    """One topic's messages: ``messages`` (list of dicts, in log order) and arrays per field.

    ``topic["x"]`` is a numpy array with one entry per message (``NaN`` where a message lacked the field
    or had ``null``); ``topic.t`` is the driver time [s]; ``len(topic)`` the message count.
    """

    name: str
    messages: list[dict[str, Any]]
    _arrays: dict[str, np.ndarray] = dataclasses.field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.messages)

    @property
    def fields(self) -> list[str]:
        keys: dict[str, None] = {}
        for m in self.messages:
            keys.update(dict.fromkeys(m))
        return list(keys)

    def __getitem__(self, field: str) -> np.ndarray:
        if field not in self._arrays:
            if self.messages and not any(field in m for m in self.messages):
                raise KeyError(f"topic {self.name!r} has no field {field!r}; fields: {', '.join(self.fields)}")
            self._arrays[field] = _to_array([m.get(field) for m in self.messages])
        return self._arrays[field]

    @property
    def t(self) -> np.ndarray:
        """``(n,)`` driver times [s]."""
        return self["t"] if self.messages else np.zeros(0)

    def stack(self, *fields: str) -> np.ndarray:
        """``(n, len(fields))`` float array of several scalar fields (``topic.stack("x", "y")``)."""
        if not self.messages:
            return np.zeros((0, len(fields)))
        return np.column_stack([np.asarray(self[f], dtype=float) for f in fields])


@dataclasses.dataclass
class RunLog:
    """Everything a run directory holds, as read by :func:`read_run`.

    Attributes:
        path: the run directory (or the directory of the ``.mcap`` file given).
        topics: topic name → :class:`Topic`.
        info: the ``/run/info`` message (``{}`` if missing).
        config: the parsed ``config.toml`` (``None`` if missing).
        summary: the parsed ``summary.json`` (``None`` if missing: the run did not end normally).
        truncated: the log ended without a footer (killed process); every complete chunk was read.
    """

    path: Path
    topics: dict[str, Topic]
    info: dict[str, Any]
    config: dict[str, Any] | None
    summary: dict[str, Any] | None
    truncated: bool

    def topic(self, name: str) -> Topic:
        """The topic ``name``; an empty :class:`Topic` if it was never written (e.g. no ground truth)."""
        return self.topics.get(name) or Topic(name=name, messages=[])

    def robot(self, robot: str, kind: str) -> Topic:
        """The per-robot topic ``/robot/{robot}/{kind}``."""
        return self.topic(robot_topic(robot, kind))

    @property
    def robots(self) -> list[str]:
        """Robot names (from ``/run/info``, else from the topic names)."""
        if self.info.get("robots"):
            return list(self.info["robots"])
        names = {n.split("/")[2] for n in self.topics if n.startswith("/robot/")}
        return sorted(names)

    @property
    def duration(self) -> float:
        """Last message time [s] (0 for an empty log)."""
        ts = [tp.messages[-1]["t"] for tp in self.topics.values() if tp.messages]
        return float(max(ts)) if ts else 0.0


def iter_messages(path: str | Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(topic, message)`` pairs of an MCAP log in file order; stops quietly at a truncated tail.

    Raises:
        FileNotFoundError: no such file.
    """
    for topic, msg, _ in _iter_with_state(path):
        yield topic, msg


def _iter_with_state(path: str | Path) -> Iterator[tuple[str, dict[str, Any], bool]]:
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Schema):
                    continue
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None or ch.topic.startswith(FOREIGN_PREFIX):
                        continue
                    yield ch.topic, json.loads(record.data), False
        except Exception:  # any failure past this point is a truncated or corrupt tail
            yield "", {}, True


def read_log(path: str | Path) -> tuple[dict[str, Topic], bool]:
    """Read an MCAP run log: (topic name → :class:`Topic`, truncated flag)."""
    msgs: dict[str, list[dict[str, Any]]] = {}
    truncated = False
    for topic, msg, broken in _iter_with_state(path):
        if broken:
            truncated = True
            break
        msgs.setdefault(topic, []).append(msg)
    if not truncated:
        truncated = not _has_footer(path)
    return {name: Topic(name=name, messages=m) for name, m in msgs.items()}, truncated


def _has_footer(path: str | Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        if size < 8:
            return False
        f.seek(size - 8)
        return f.read(8) == b"\x89MCAP0\r\n"


def read_run(run_dir: str | Path) -> RunLog:
    """Read a run directory (or a ``log.mcap`` path) into a :class:`RunLog`.

    Raises:
        FileNotFoundError: the directory has no ``log.mcap`` (the message names the path).
    """
    p = Path(run_dir)
    log_path = p if p.suffix == ".mcap" else p / LOG_NAME
    if not log_path.is_file():
        raise FileNotFoundError(f"no run log at {str(log_path)!r}")
    directory = log_path.parent
    topics, truncated = read_log(log_path)
    info_topic = topics.get("/run/info")
    info = dict(info_topic.messages[0]) if info_topic and info_topic.messages else {}
    config = None
    cfg_path = directory / CONFIG_NAME
    if cfg_path.is_file():
        config = tomllib.loads(cfg_path.read_text(encoding="utf-8"))
    summary = None
    sum_path = directory / SUMMARY_NAME
    if sum_path.is_file():
        summary = json.loads(sum_path.read_text(encoding="utf-8"))
    return RunLog(path=directory, topics=topics, info=info, config=config, summary=summary, truncated=truncated)


# -- run directory -----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunDirectory:
    """Paths inside one run directory (see the module docstring)."""

    root: Path

    @property
    def log(self) -> Path:
        return self.root / LOG_NAME

    @property
    def config(self) -> Path:
        return self.root / CONFIG_NAME

    @property
    def summary(self) -> Path:
        return self.root / SUMMARY_NAME

    @property
    def report(self) -> Path:
        return self.root / REPORT_NAME

    @property
    def figures(self) -> Path:
        return self.root / FIGURES_DIR

    def create(self) -> RunDirectory:
        """Make the directory (and ``figures/``).

        Raises:
            ConfigError: the directory already holds a log (a run is never overwritten).
        """
        self.root.mkdir(parents=True, exist_ok=True)
        if self.log.exists():
            raise ConfigError(f"run directory {str(self.root)!r} already holds a log; choose another --out")
        self.figures.mkdir(exist_ok=True)
        return self


def default_run_dir(base: str | Path, name: str, *, seed: int, stamp: str | None = None) -> Path:
    """``base/<name>-<YYYYmmdd-HHMMSS>-s<seed>`` (a fresh name; ``-2``, ``-3``... appended if taken)."""
    stamp = stamp or time.strftime("%Y%m%d-%H%M%S")
    root = Path(base) / f"{name}-{stamp}-s{seed}"
    candidate, k = root, 2
    while candidate.exists():
        candidate = root.with_name(f"{root.name}-{k}")
        k += 1
    return candidate
