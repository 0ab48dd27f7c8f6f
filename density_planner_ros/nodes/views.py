"""The standard views of a check: ``risk_markers`` (visualization_msgs/MarkerArray) and the
nav_msgs/Path beside every ReferenceTrajectory, written straight to CDR.

Why CDR by hand: a marker array of a whole 8-segment plan with its reachable set holds
~15,000 points. Built as rclpy message objects (one ``Point`` and one ``ColorRGBA`` per
point, converted again on publish) that took ~200 ms of the check, several times the
estimate itself. Here the point and colour arrays go from numpy into the CDR stream in one
copy each (``Publisher.publish`` takes the serialized bytes as they are), and the
per-point colours come from one vectorised colour map. The bytes are exactly what rclpy
writes for the same message (``test/test_views.py`` compares them with
``rclpy.serialization.serialize_message`` and deserializes them back), so every
subscriber, bag and viewer sees an ordinary message.

Content of ``risk_markers`` (namespaces): ``obstacles`` (cylinders for the car, spheres for
the hovercraft, grey), ``reference`` (one LINE_STRIP per segment: green = the segment's
prefix is certified safe, red = not, blue = no verdict), ``reachable`` (POINTS: samples of
the initial support pushed through the flow, every ``stride``-th step, coloured by their
density relative to the densest sample of that step: dark blue = low, yellow = high),
after one DELETEALL so a viewer drops the previous plan's markers.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from density_planner_ros.core.model.settings import setting, validate_settings
from density_planner_ros.core.world.geometry import Obstacle

#: visualization_msgs/Marker constants used here (the message's own values)
CYLINDER, SPHERE, LINE_STRIP, POINTS = 3, 2, 4, 8
ADD, DELETEALL = 0, 3

#: segment verdict -> RGBA of its reference LINE_STRIP
SAFE_RGBA = (0.1, 0.8, 0.1, 1.0)
UNSAFE_RGBA = (0.9, 0.1, 0.1, 1.0)
UNKNOWN_RGBA = (0.2, 0.3, 0.9, 1.0)
OBSTACLE_RGBA = (0.4, 0.4, 0.4, 0.8)


@dataclass(frozen=True)
class MarkerSettings:
    """How much of the reachable set the markers of a check draw (risk_estimator's
    /risk_markers, path_monitor's path_risk/markers): 150 samples every 5th step are as
    many points as 300 every 10th, at half the push (benchmarks/marker_latency.py)."""

    marker_samples: int = setting(150, "Samples drawn in the markers' reachable set; 0 = no "
                                  "reachable set", range=(0, 100000))
    marker_stride: int = setting(5, "Draw the reachable set every this many steps",
                                 range=(1, 1000))

    def __post_init__(self) -> None:
        validate_settings(self)


class _Cdr:
    """Little-endian CDR (XCDR1, what rmw_fastrtps writes for ROS 2) of one message.

    Alignment counts from the end of the 4-byte encapsulation header, as in the spec."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def i32(self, v: int) -> None:
        self.align(4)
        self.buf += struct.pack("<i", int(v))

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += struct.pack("<I", int(v))

    def boolean(self, v: bool) -> None:
        self.buf += b"\x01" if v else b"\x00"

    def f64s(self, *vals: float) -> None:
        self.align(8)
        self.buf += struct.pack(f"<{len(vals)}d", *vals)

    def f32s(self, *vals: float) -> None:
        self.align(4)
        self.buf += struct.pack(f"<{len(vals)}f", *vals)

    def string(self, s: str) -> None:
        data = s.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.buf += data

    def array(self, a: np.ndarray, dtype: str, align: int) -> None:
        """A sequence of fixed-size messages of one primitive type (Point: 3 x float64,
        ColorRGBA: 4 x float32): the count, then the rows in one copy."""
        self.u32(a.shape[0])
        if a.shape[0]:
            self.align(align)
            self.buf += np.ascontiguousarray(a, dtype=dtype).tobytes()

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.i32(stamp_ns // 1_000_000_000)
        self.u32(stamp_ns % 1_000_000_000)
        self.string(frame_id)

    def bytes(self) -> bytes:
        return bytes(self.buf)


@dataclass(frozen=True)
class MarkerData:
    """One visualization_msgs/Marker (the fields this package sets; the rest default)."""

    ns: str
    id: int
    type: int
    action: int = ADD
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    points: np.ndarray | None = None        # (n, 3)
    colors: np.ndarray | None = None        # (n, 4)


_EMPTY_POINTS = np.zeros((0, 3))
_EMPTY_COLORS = np.zeros((0, 4))


def marker_array_cdr(markers: Sequence[MarkerData], frame_id: str, stamp_ns: int) -> bytes:
    """The serialized visualization_msgs/MarkerArray of ``markers`` (one frame and stamp)."""
    w = _Cdr()
    w.u32(len(markers))
    for m in markers:
        w.header(stamp_ns, frame_id)
        w.string(m.ns)
        w.i32(m.id)
        w.i32(m.type)
        w.i32(m.action)
        w.f64s(*m.position, 0.0, 0.0, 0.0, 1.0)           # pose: position, orientation
        w.f64s(*m.scale)
        w.f32s(*m.color)
        w.i32(0)                                          # lifetime: forever
        w.u32(0)
        w.boolean(False)                                  # frame_locked
        w.array(_EMPTY_POINTS if m.points is None else m.points, "<f8", 8)
        w.array(_EMPTY_COLORS if m.colors is None else m.colors, "<f4", 4)
        w.string("")                                      # texture_resource
        w.header(0, "")                                   # texture: header,
        w.string("")                                      #   format,
        w.u32(0)                                          #   data
        w.u32(0)                                          # uv_coordinates
        w.string("")                                      # text
        w.string("")                                      # mesh_resource
        w.string("")                                      # mesh_file: filename,
        w.u32(0)                                          #   data
        w.boolean(False)                                  # mesh_use_embedded_materials
    return w.bytes()


def path_cdr(positions: np.ndarray, yaw: np.ndarray, frame_id: str, stamp_ns: int) -> bytes:
    """The serialized nav_msgs/Path of a plan's states: one pose per state (``positions``
    (n, 3), heading ``yaw`` (n,)), every pose with the path's stamp and frame."""
    w = _Cdr()
    w.header(stamp_ns, frame_id)
    w.u32(positions.shape[0])
    frame = frame_id.encode("utf-8") + b"\x00"
    half = 0.5 * np.asarray(yaw, dtype=float)
    for (x, y, z), s, c in zip(np.asarray(positions, dtype=float).tolist(),
                               np.sin(half).tolist(), np.cos(half).tolist()):
        w.i32(stamp_ns // 1_000_000_000)
        w.u32(stamp_ns % 1_000_000_000)
        w.u32(len(frame))
        w.buf += frame
        w.f64s(x, y, z, 0.0, 0.0, s, c)
    return w.bytes()


def density_colors(rel: np.ndarray) -> np.ndarray:
    """(n, 4) RGBA of relative densities in [0, 1] (non-finite = 0): dark blue at 0,
    yellow at 1, alpha 0.8 (a cheap viridis-like map)."""
    w = np.clip(np.nan_to_num(np.asarray(rel, dtype=float), nan=0.0, posinf=0.0,
                              neginf=0.0), 0.0, 1.0)
    return np.column_stack([0.27 + 0.72 * w ** 1.5, 0.9 * w ** 0.7,
                            0.33 + 0.3 * np.sin(math.pi * w) - 0.2 * w,
                            np.full(w.shape, 0.8)])


def obstacle_markers(obstacles: Sequence[Obstacle], hover: bool) -> list[MarkerData]:
    """The world's obstacles: spheres (hovercraft) or 0.5 m tall cylinders (car)."""
    out = []
    for i, o in enumerate(obstacles):
        z = float(o.center[2]) if hover else 0.25
        out.append(MarkerData("obstacles", i, SPHERE if hover else CYLINDER,
                              position=(float(o.center[0]), float(o.center[1]), z),
                              scale=(2 * o.radius, 2 * o.radius,
                                     2 * o.radius if hover else 0.5),
                              color=OBSTACLE_RGBA))
    return out


def reference_markers(positions: np.ndarray, steps_per_segment: int,
                      segment_safe: dict[int, bool]) -> list[MarkerData]:
    """One 3 cm LINE_STRIP per segment of a plan (``positions``: (N*L+1, 3)), coloured by
    the segment's verdict (``segment_safe``; absent = no verdict)."""
    L = steps_per_segment
    out = []
    for j in range((positions.shape[0] - 1) // L):
        safe = segment_safe.get(j)
        color = SAFE_RGBA if safe else UNSAFE_RGBA if safe is False else UNKNOWN_RGBA
        out.append(MarkerData("reference", j, LINE_STRIP, scale=(0.03, 0.0, 0.0),
                              color=color, points=positions[j * L:(j + 1) * L + 1]))
    return out


def reachable_marker(chunks: Sequence[tuple[np.ndarray, np.ndarray]]) -> MarkerData:
    """The reachable set as 2 cm POINTS. ``chunks``: per segment, the positions
    (steps, n, 3) of its pushed samples at the drawn steps and their log densities
    (steps, n) (n may shrink from segment to segment: samples that left the flow's domain
    are dropped). Each step is coloured relative to its densest sample; samples with a
    non-finite density are left out."""
    points, rels = [_EMPTY_POINTS], [np.zeros(0)]
    for pos, log_rho in chunks:
        finite = np.isfinite(log_rho)
        top = np.max(np.where(finite, log_rho, -np.inf), axis=1, keepdims=True)
        top = np.where(np.isfinite(top), top, 0.0)
        rel = np.exp(np.where(finite, log_rho - top, -np.inf))
        keep = finite.reshape(-1)
        points.append(pos.reshape(-1, 3)[keep])
        rels.append(rel.reshape(-1)[keep])
    return MarkerData("reachable", 0, POINTS, scale=(0.02, 0.02, 0.0),
                      points=np.concatenate(points), colors=density_colors(np.concatenate(rels)))


def reachable_set(scenario: Any, flow: Any, samples: int, stride: int, seed: int
                  ) -> MarkerData:
    """The reachable-set marker of a checked plan: ``samples`` draws of the initial support
    (seeded) pushed through ``flow`` (one batched push per segment), every ``stride``-th
    step, coloured by their learned density."""
    # local: torch (core.risk estimators)
    from density_planner_ros.core.risk import reachable_points
    chunks = [(positions_3d(pos), log_rho) for pos, log_rho in
              reachable_points(scenario, flow, samples, stride, seed)]
    return reachable_marker(chunks)


def clear_marker() -> MarkerData:
    """DELETEALL: a viewer forgets the previous plan's markers first."""
    return MarkerData("", 0, 0, action=DELETEALL)


def positions_3d(positions: np.ndarray) -> np.ndarray:
    """(..., 3) positions from (..., 2) or (..., 3) ones (z = 0 for the planar car)."""
    out = np.zeros(positions.shape[:-1] + (3,))
    out[..., :positions.shape[-1]] = positions
    return out


def trajectory_path_cdr(msg: Any, state_dim: int, position_dim: int) -> bytes:
    """The serialized nav_msgs/Path beside a ReferenceTrajectory message ``msg``: its states
    (positions and headings), with the trajectory's own stamp and frame."""
    states = np.asarray(msg.states, dtype=float).reshape(-1, state_dim)
    stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    return path_cdr(positions_3d(states[:, :position_dim]), states[:, -1],
                    msg.header.frame_id, stamp_ns)
