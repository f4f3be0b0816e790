"""ManipulationModelling: the seed's vocabulary of manipulation constraints on top of KOMO.

Each method only adds KOMO objectives (and helper frames); the meaning of every constraint
follows rai's manipulation helper, names and argument order follow the seed in snake_case.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from planners.errors import InvalidArgumentError, UnknownNameError
from planners.geom.shapes import ST
from planners.kin.config import Config
from planners.kin.joints import JT
from planners.komo.features import FS
from planners.komo.komo import KOMO, OT
from planners.optim import nlp
from planners.optim.nlp import FEASIBILITY_TOLERANCE, SolverOptions, SolverReturn

TOP_GRASPS = {
    "xz": (FS.scalarProductXY, FS.scalarProductXZ, FS.scalarProductYZ),
    "yz": (FS.scalarProductYY, FS.scalarProductXZ, FS.scalarProductYZ),
    "xy": (FS.scalarProductXY, FS.scalarProductXZ, FS.scalarProductZZ),
    "zy": (FS.scalarProductXX, FS.scalarProductXZ, FS.scalarProductZZ),
    "yx": (FS.scalarProductYY, FS.scalarProductYZ, FS.scalarProductZZ),
    "zx": (FS.scalarProductYX, FS.scalarProductYZ, FS.scalarProductZZ),
}
BOX_GRASPS = {
    "x": (np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0], [0, 0, 1.0]]), (FS.scalarProductXY, FS.scalarProductXZ)),
    "y": (np.array([[0, 1.0, 0]]), np.array([[1.0, 0, 0], [0, 0, 1.0]]), (FS.scalarProductXX, FS.scalarProductXZ)),
    "z": (np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0], [0, 1.0, 0]]), (FS.scalarProductXX, FS.scalarProductXY)),
}
PLACEMENTS = {  # direction: (size index, vector feature, sign of the world-z target, alignment features)
    "x": (0, FS.vectorX, 1.0, (FS.scalarProductXX, FS.scalarProductYX)),
    "y": (1, FS.vectorY, 1.0, (FS.scalarProductXY, FS.scalarProductYY)),
    "z": (2, FS.vectorZ, 1.0, (FS.scalarProductXZ, FS.scalarProductYZ)),
    "xNeg": (0, FS.vectorX, -1.0, (FS.scalarProductXX, FS.scalarProductYX)),
    "yNeg": (1, FS.vectorY, -1.0, (FS.scalarProductXY, FS.scalarProductYY)),
    "zNeg": (2, FS.vectorZ, -1.0, (FS.scalarProductXZ, FS.scalarProductYZ)),
}


def _check_direction(kind: str, value: str, valid: dict) -> None:
    if value not in valid:
        raise UnknownNameError(kind, value, list(valid))


class ManipulationModelling:
    """Builds KOMO problems from manipulation primitives (see the seed tutorial)."""

    # Grasp problems whose first solve is infeasible are solved again from the start with the
    # gripper's own joint (the wrist, the last joint above it) turned by these angles [rad]: a grasp's
    # orientation constraints hold at wrist angles pi apart (fingers swapped); from the start the
    # local solver may reach the grasp by turning the whole arm and end pressed into an obstacle,
    # while a start turned by a quarter turn either way leads it to the other branch through the
    # wrist alone. Deterministic; () turns it off. A retry that starts in the right branch converges
    # quickly (9-50 evaluations on bench_planning's random box grasps, against 100-180 for a failing
    # solve), so each retry gets at most RETRY_EVALS evaluations: an infeasible problem costs
    # about twice one solve instead of three times. Retries cap the multipliers at
    # RETRY_LAMBDA_MAX: from a turned start, larger ones overshoot the grasp's alignment (the
    # tutorial's obstacle cell loses a placement at 1000 that 100 finds).
    # A start near a joint limit is moved LIMIT_CLEARANCE [rad] inside the limits first: from there
    # (the last grasp of the tutorial's top-box cell) the solver ran into the bounds and stayed
    # there (that cell: 2/6, rai 6/6); as a retry after such a failure this start found all six,
    # as the first start it saves the failed solve (the cell's median 1.75 -> 0.87 ms). The start
    # as given is the last retry.
    # The same turns serve a start stuck on an alignment (the last grasp's gripper axes exactly
    # along the box's where this grasp wants them across: a scalar product at +-1 has no
    # gradient): the first solve goes on from the turned start of lowest merit where it escapes
    # (``nlp.solve``'s shifts; evaluated only where a stuck row is seen). In the tutorial's top-box
    # cell every first solve is then feasible (87 evaluations for the six, 164 before).
    WRIST_TURNS = (np.pi / 2, -np.pi / 2)
    RETRY_EVALS = 60
    RETRY_LAMBDA_MAX = 100.0
    LIMIT_CLEARANCE = 0.5

    def __init__(self, info: str = "", *, options: SolverOptions | None = None,
                 wrist_turns: Sequence[float] = WRIST_TURNS) -> None:
        self.info = info
        self.komo = KOMO()
        self.ret: SolverReturn | None = None
        self.path: np.ndarray | None = None
        self.options = options or SolverOptions()
        self.wrist_turns = tuple(float(t) for t in wrist_turns)
        if not all(np.isfinite(self.wrist_turns)):
            raise InvalidArgumentError(f"wrist_turns {list(wrist_turns)}: expected finite angles [rad]")
        self._grippers: list[str] = []  # the gripper frames of the grasps added

    # --- setups ------------------------------------------------------------------------
    def _common(self, C: Config, accumulated_collisions: bool, joint_limits: bool) -> None:
        self.komo.set_config(C, accumulated_collisions)
        if accumulated_collisions:
            self.komo.add_objective([], FS.accumulatedCollisions, [], OT.eq, [1e0])
        if joint_limits:
            self.komo.add_objective([], FS.jointLimits, [], OT.ineq, [1e0])

    def setup_inverse_kinematics(self, C: Config, homing_scale: float = 1e-1, accumulated_collisions: bool = True,
                                 joint_limits: bool = True, quaternion_norms: bool = True) -> None:
        """One phase, one slice."""
        self.komo.set_timing(1.0, 1, 1.0, 0)
        self._common(C, accumulated_collisions, joint_limits)
        self.komo.add_control_objective([], 0, homing_scale)

    def setup_sequence(self, C: Config, K: int, homing_scale: float = 1e-2, velocity_scale: float = 1e-1,
                       accumulated_collisions: bool = True, joint_limits: bool = True,
                       quaternion_norms: bool = True) -> None:
        """K phases of one slice each (waypoints), with homing and velocity costs."""
        self.komo.set_timing(float(K), 1, 1.0, 1)
        self._common(C, accumulated_collisions, joint_limits)
        self.komo.add_control_objective([], 0, homing_scale)
        self.komo.add_control_objective([], 1, velocity_scale)

    def setup_motion(self, C: Config, K: int, steps_per_phase: int, homing_scale: float = 0.0,
                     acceleration_scale: float = 1e-1, accumulated_collisions: bool = True,
                     joint_limits: bool = True, quaternion_norms: bool = True) -> None:
        """K phases of ``steps_per_phase`` slices, acceleration costs, zero velocity at the end."""
        self.komo.set_timing(float(K), steps_per_phase, 1.0, 2)
        self._common(C, accumulated_collisions, joint_limits)
        if homing_scale > 0:
            self.komo.add_control_objective([], 0, homing_scale)
        self.komo.add_control_objective([], 2, acceleration_scale)
        self.komo.add_objective([float(K)], FS.qItself, [], OT.eq, [1e0], None, 1)

    def setup_pick_and_place_waypoints(self, C: Config, gripper: str, obj: str, homing_scale: float = 1e-2,
                                       velocity_scale: float = 1e-1, accumulated_collisions: bool = True,
                                       joint_limits: bool = True, quaternion_norms: bool = False) -> None:
        """Two waypoints: grasp at 1 (the object snaps to a stable free frame under the gripper), place at 2."""
        self.setup_sequence(C, 2, homing_scale, velocity_scale, accumulated_collisions, joint_limits,
                            quaternion_norms)
        self.add_stable_frame(JT.free, gripper, "obj_grasp", init_frame=obj)
        self.snap_switch(1.0, "obj_grasp", obj)

    def setup_point_to_point_motion(self, C: Config, q1: Sequence[float], homing_scale: float = 1e-2,
                                    acceleration_scale: float = 1e-1, accumulated_collisions: bool = True,
                                    joint_limits: bool = True, quaternion_norms: bool = False, *,
                                    fix_end: bool = False) -> None:
        """One phase of 50 slices from C's state to q1 with acceleration costs. ``fix_end``: hold the
        last slice at q1 as a boundary condition (constraints there are the waypoint problem's),
        instead of an equality constraint."""
        self.setup_motion(C, 1, 50, homing_scale, acceleration_scale, accumulated_collisions, joint_limits,
                          quaternion_norms)
        self.komo.init_with_waypoints([q1], 1, interpolate=True,
                                      q_home_interpolate=0.2 if homing_scale > 1e-2 else 0.0)
        if fix_end:
            self.komo.fix_end(q1)
        else:
            self.komo.add_objective([1.0], FS.qItself, [], OT.eq, [1e0], q1)

    def add_stable_frame(self, joint_type: JT, parent: str, name: str, init_frame=None,
                         marker_size: float = -1.0):
        """A frame with stable (shared, optimized) DOFs; ``init_frame`` a frame name or a FramePose."""
        if isinstance(init_frame, str):
            f = self.komo.add_frame_dof(name, parent, joint_type, True, init_name=init_frame)
        else:
            f = self.komo.add_frame_dof(name, parent, joint_type, True, init_frame=init_frame)
        if marker_size > 0:
            f.set_shape(ST.marker, [marker_size]).set_color([1.0, 0.0, 1.0])
        return f

    # --- grasps ------------------------------------------------------------------------
    def grasp_top_box(self, time: float, gripper: str, obj: str, grasp_direction: str = "xz") -> None:
        """Centered, axis-aligned grasp of a box ('xz', 'yz', 'xy', 'zy', 'yx', 'zx')."""
        _check_direction("grasp direction", grasp_direction, TOP_GRASPS)
        align = TOP_GRASPS[grasp_direction]
        self._grippers.append(gripper)
        self.komo.add_objective([time], FS.positionDiff, [gripper, obj], OT.eq, [1e1])
        for feature in align:
            self.komo.add_objective([time - 0.2, time], feature, [obj, gripper], OT.eq, [1e0])

    def _box_size(self, obj: str) -> np.ndarray:
        f = self.komo.C.get_frame(obj)
        st, size = f.get_shape_type(), f.get_size()
        if st in (ST.box, ST.ssBox):
            return size[:3].copy()
        if st in (ST.cylinder, ST.ssCylinder, ST.capsule):
            return np.array([2 * size[1], 2 * size[1], size[0] + (2 * size[1] if st == ST.capsule else 0.0)])
        raise InvalidArgumentError(f"frame {obj!r} has shape {st}; expected a box, cylinder or capsule")

    def grasp_box(self, time: float, gripper: str, obj: str, palm: str, grasp_direction: str = "x",
                  margin: float = 0.02) -> None:
        """Squeeze a box along its x, y or z axis, anywhere within ``margin`` [m] of its faces (a side
        shorter than twice the margin at its middle: rai's bound, half the side minus the margin,
        would leave no room there, which rai's looser feasibility tolerance lets through)."""
        _check_direction("grasp direction", grasp_direction, BOX_GRASPS)
        x_line, yz_plane, align = BOX_GRASPS[grasp_direction]
        self._grippers.append(gripper)
        room = np.maximum(0.5 * self._box_size(obj) - margin, 0.0)
        self.komo.add_objective([time], FS.positionRel, [gripper, obj], OT.eq, x_line * 1e1)
        self.komo.add_objective([time], FS.positionRel, [gripper, obj], OT.ineq, yz_plane * 1e1, room)
        self.komo.add_objective([time], FS.positionRel, [gripper, obj], OT.ineq, yz_plane * -1e1, -room)
        for feature in align:
            self.komo.add_objective([time - 0.2, time], feature, [gripper, obj], OT.eq, [1e0])
        self.komo.add_objective([time - 0.3, time], FS.distance, [palm, obj], OT.ineq, [1e1], [-0.001])

    def grasp_cylinder(self, time: float, gripper: str, obj: str, palm: str, margin: float = 0.02) -> None:
        """Squeeze a cylinder or capsule normal to its axis, within ``margin`` of its ends."""
        frame = self.komo.C.get_frame(obj)
        if frame.get_shape_type() not in (ST.cylinder, ST.capsule, ST.ssCylinder):
            kind = frame.get_shape_type().name if frame.get_shape_type() is not None else "no shape"
            raise InvalidArgumentError(f"grasp_cylinder: {obj!r} is a {kind}; it grasps a cylinder, ssCylinder or "
                                       "capsule (a box: grasp_box or grasp_top_box)")
        room = max(0.5 * frame.get_size()[0] - margin, 0.0)  # a cylinder shorter than twice the margin: its middle
        self._grippers.append(gripper)
        self.komo.add_objective([time], FS.positionRel, [gripper, obj], OT.eq, np.array([[1.0, 0, 0], [0, 1.0, 0]]) * 1e1)
        self.komo.add_objective([time], FS.positionRel, [gripper, obj], OT.ineq, np.array([[0, 0, 1.0]]) * 1e1,
                                [0.0, 0.0, room])
        self.komo.add_objective([time], FS.positionRel, [gripper, obj], OT.ineq, np.array([[0, 0, 1.0]]) * -1e1,
                                [0.0, 0.0, -room])
        self.komo.add_objective([time - 0.2, time], FS.scalarProductXZ, [gripper, obj], OT.eq, [1e0])
        self.komo.add_objective([time - 0.3, time], FS.distance, [palm, obj], OT.ineq, [1e1], [-0.001])

    # --- placing and pushing ----------------------------------------------------------
    def place_box(self, time: float, obj: str, table: str, palm: str | None, place_direction: str = "z",
                  margin: float = 0.02) -> None:
        """Place a box (or cylinder) on a table resting on the face ``place_direction`` points away from."""
        _check_direction("place direction", place_direction, PLACEMENTS)
        idx, vec, sign, align = PLACEMENTS[place_direction]
        size = self._box_size(obj)
        table_size = self.komo.C.get_frame(table).get_size()[:3]
        rel = 0.5 * (size[idx] + table_size[2])
        self.komo.add_objective([time], FS.positionDiff, [obj, table], OT.eq, 1e1 * np.array([[0, 0, 1.0]]),
                                [0.0, 0.0, rel])
        self.komo.add_objective([time], FS.positionRel, [obj, table], OT.ineq, 1e1 * np.array([[1.0, 0, 0], [0, 1.0, 0]]),
                                0.5 * table_size - margin)
        self.komo.add_objective([time], FS.positionRel, [obj, table], OT.ineq, -1e1 * np.array([[1.0, 0, 0], [0, 1.0, 0]]),
                                -0.5 * table_size + margin)
        self.komo.add_objective([time - 0.2, time], vec, [obj], OT.eq, [0.5], [0.0, 0.0, sign])
        for feature in align:
            self.komo.add_objective([time - 0.2, time], feature, [table, obj], OT.eq, [1e0])
        if palm is not None:
            self.komo.add_objective([time - 0.3, time], FS.distance, [palm, table], OT.ineq, [1e1], [-0.001])

    def straight_push(self, time_interval: Sequence[float], obj: str, gripper: str, table: str) -> str:
        """Push ``obj`` in a straight line over the interval; returns the helper frame at the push start."""
        helper = f"_straight_pushStart_{gripper}_{obj}_{time_interval[0]}"
        if not self.komo.C.has_frame(helper):
            self.komo.add_frame_dof(helper, obj, JT.hingeZ, True)
        self.komo.add_objective([time_interval[1]], FS.AlignYWithDiff, [helper, obj], OT.eq, [1e0], None, 1)
        self.komo.add_objective([time_interval[0]], FS.negDistance, [gripper, obj], OT.eq, [1e1], [-0.025])
        self.komo.add_objective([time_interval[0]], FS.positionRel, [gripper, helper], OT.eq,
                                1e1 * np.array([[1.0, 0, 0], [0, 0, 1.0]]))
        self.komo.add_objective([time_interval[0]], FS.positionRel, [gripper, helper], OT.ineq,
                                1e1 * np.array([[0, 1.0, 0]]), [0.0, -0.02, 0.0])
        self.komo.add_objective([time_interval[0]], FS.scalarProductYY, [gripper, helper], OT.ineq, [-1e0], [0.2])
        self.komo.add_objective([time_interval[0]], FS.scalarProductYZ, [gripper, helper], OT.ineq, [-1e0], [0.2])
        self.komo.add_objective([time_interval[0]], FS.vectorXDiff, [gripper, helper], OT.eq, [1e0])
        self.freeze_relative_pose([time_interval[1]], gripper, obj)
        return helper

    def pull(self, times: Sequence[float], obj: str, gripper: str, table: str) -> None:
        """Pull ``obj`` over the table with a top-down gripper pressing on it."""
        self.komo.add_frame_dof("_pull_end", table, JT.transXYPhi, True, init_name=obj)
        up = np.array([0.0, 0.0, 1.0])
        for t in times[:2]:
            self.komo.add_objective([t], FS.vectorZ, [gripper], OT.eq, [1e1], up)
            self.komo.add_objective([t], FS.vectorZ, [obj], OT.eq, [1e1], up)
        self.komo.add_objective([times[1]], FS.positionDiff, [obj, "_pull_end"], OT.eq, [1e1])
        self.komo.add_objective([times[0]], FS.positionRel, [gripper, obj], OT.eq, 1e1 * np.array([[1.0, 0, 0], [0, 1.0, 0]]))
        self.komo.add_objective([times[0]], FS.negDistance, [gripper, obj], OT.eq, [1e1], [-0.005])

    # --- generic -----------------------------------------------------------------------
    def no_collisions(self, time_interval: Sequence[float], objs: Sequence[str], margin: float = 0.001,
                      scale: float = 1e1) -> None:
        """Distance at least ``margin`` [m] between each consecutive pair of ``objs``."""
        if len(objs) % 2:
            raise InvalidArgumentError(f"no_collisions takes pairs of frames, got {list(objs)}")
        for i in range(0, len(objs), 2):
            self.komo.add_objective(time_interval, FS.negDistance, [objs[i], objs[i + 1]], OT.ineq, [scale], [-margin])

    def freeze_joint(self, time_interval: Sequence[float], joints: Sequence[str]) -> None:
        self.komo.add_objective(time_interval, FS.qItself, joints, OT.eq, [1e1], None, 1)

    def freeze_relative_pose(self, time_interval: Sequence[float], obj: str, rel_from: str) -> None:
        self.komo.add_objective(time_interval, FS.poseRel, [obj, rel_from], OT.eq, [1e1], None, 1)

    def snap_switch(self, time: float, parent: str, obj: str) -> None:
        self.komo.add_rigid_switch(time, [parent, obj])

    def target_relative_xy_position(self, time: float, obj: str, relative_to: str, pos: Sequence[float]) -> None:
        """Place ``obj`` at (x, y) in ``relative_to``'s coordinates (the caller's list is not modified)."""
        if len(pos) not in (2, 3) or not np.all(np.isfinite(np.asarray(pos, dtype=float))):
            raise InvalidArgumentError(f"position {list(pos)}: expected 2 or 3 finite values [m] (x, y)")
        target = list(pos) + [0.0] * (3 - len(pos))
        self.komo.add_objective([time], FS.positionRel, [obj, relative_to], OT.eq,
                                1e1 * np.array([[1.0, 0, 0], [0, 1.0, 0]]), target)

    def target_x_orientation(self, time: float, obj: str, x_vector: Sequence[float]) -> None:
        self.komo.add_objective([time], FS.vectorX, [obj], OT.eq, [1e1], x_vector)

    def bias(self, time: float, q_bias: Sequence[float], scale: float = 1e0) -> None:
        """A squared potential pulling the joint state toward ``q_bias``."""
        self.komo.add_objective([time], FS.qItself, [], OT.sos, [scale], q_bias)

    def _helper_at(self, time: float, gripper: str, kind: str) -> str:
        helper = f"_{gripper}_{kind}_{time}"
        self.add_stable_frame(JT.none, "", helper, self.komo.get_frame(gripper, time))
        return helper

    def retract(self, time_interval: Sequence[float], gripper: str, dist: float = 0.03) -> None:
        """Move back along the gripper's z by at least ``dist`` [m], keeping orientation and lateral position."""
        helper = self._helper_at(time_interval[0], gripper, "retract")
        self.komo.add_objective(time_interval, FS.positionRel, [gripper, helper], OT.eq, 1e2 * np.array([[1.0, 0, 0]]))
        self.komo.add_objective(time_interval, FS.quaternionDiff, [gripper, helper], OT.eq, [1e2])
        self.komo.add_objective([time_interval[1]], FS.positionRel, [gripper, helper], OT.ineq,
                                -1e2 * np.array([[0, 0, 1.0]]), [0.0, 0.0, dist])

    def approach(self, time_interval: Sequence[float], gripper: str, dist: float = 0.03) -> None:
        """Come in along the gripper's final z from at least ``dist`` [m] away."""
        helper = self._helper_at(time_interval[1], gripper, "approach")
        self.komo.add_objective(time_interval, FS.positionRel, [gripper, helper], OT.eq, 1e2 * np.array([[1.0, 0, 0]]))
        self.komo.add_objective(time_interval, FS.quaternionDiff, [gripper, helper], OT.eq, [1e2])
        self.komo.add_objective([time_interval[0]], FS.positionRel, [gripper, helper], OT.ineq,
                                -1e2 * np.array([[0, 0, 1.0]]), [0.0, 0.0, dist])

    def retract_push(self, time_interval: Sequence[float], gripper: str, dist: float) -> None:
        """Leave the push pose (held at the interval's start) backwards and up by ``dist`` [m]."""
        self._push_clearance(time_interval, gripper, dist, "retractPush", pose_at=0)

    def approach_push(self, time_interval: Sequence[float], gripper: str, dist: float) -> None:
        """Reach the push pose (at the interval's end) from behind and above by ``dist`` [m]."""
        self._push_clearance(time_interval, gripper, dist, "approachPush", pose_at=1)

    def _push_clearance(self, time_interval: Sequence[float], gripper: str, dist: float, kind: str,
                        pose_at: int) -> None:
        """No sideways motion relative to the push pose over the interval; at the interval's other
        end, at least ``dist`` behind it and above it."""
        helper = self._helper_at(time_interval[pose_at], gripper, kind)
        away = [time_interval[1 - pose_at]]
        self.komo.add_objective(time_interval, FS.positionRel, [gripper, helper], OT.eq, np.array([[1.0, 0, 0]]))
        self.komo.add_objective(away, FS.positionRel, [gripper, helper], OT.ineq,
                                np.array([[0, 1.0, 0]]), [0.0, -dist, 0.0])
        self.komo.add_objective(away, FS.positionRel, [gripper, helper], OT.ineq,
                                -1e2 * np.array([[0, 0, 1.0]]), [0.0, 0.0, dist])

    # --- solving and using solutions --------------------------------------------------------
    def solve(self, verbose: int = 0) -> np.ndarray:
        """Solve; returns the path [slices x DOFs] (also on failure: check ``feasible``). A grasp
        problem whose start has a joint within ``LIMIT_CLEARANCE`` of a limit starts with every
        joint that far inside; where that start is stuck on a grasp constraint (an alignment at a
        stationary point, see ``nlp.solve``) the solve goes on from the best of it and the
        wrist-turned starts (``WRIST_TURNS``); an infeasible one is solved again from the
        wrist-turned starts and from the start as given, in parallel threads (the first feasible
        in that order is kept: as if one after the other); ``wrist_turns=()`` turns all three off."""
        k = self.komo
        x0 = k._x if k.n_vars else None  # n_vars builds the model and its start (solving replaces k._x)
        grasp = x0 is not None and bool(self.wrist_turns) and bool(self._grippers)
        wrist = self._wrist_dof() if grasp else None
        shifts = None if wrist is None else self._wrist_shifts(wrist)
        path = k.solve(self.options, shifts, self.LIMIT_CLEARANCE if grasp else 0.0)  # (the solver moves the start)
        if grasp and not k.ret.feasible:  # the retries in parallel; the first feasible in their order wins
            inside = self._inside_limits(x0)
            lo, hi = k.C.get_joint_limits()
            retry = dataclasses.replace(self.options, stop_evals=min(self.options.stop_evals, self.RETRY_EVALS),
                                        lambda_max=min(self.options.lambda_max, self.RETRY_LAMBDA_MAX))
            base = x0 if inside is None else inside
            if k.ret.start:  # it went on from a turned start: the retries turn that one (back to base, too)
                base = self._wrist_turned(base, wrist, self.wrist_turns[k.ret.start - 1], lo, hi)
            starts = [] if wrist is None else [self._wrist_turned(base, wrist, t, lo, hi) for t in self.wrist_turns]
            if k.solve_from(starts + ([] if inside is None else [x0]), retry):
                path = k.get_path()  # else the first solve's answer stays
        self.ret = k.ret
        self.path = path
        if verbose > 0:
            print(f"  -- {'feasible' if self.ret.feasible else 'infeasible'}: {self.info}\n     {self.ret}")
            if verbose > 1 and not self.ret.feasible:
                self.report(print_out=True)
        return path

    def _wrist_shifts(self, wrist: int) -> tuple[np.ndarray, np.ndarray]:
        """``nlp.solve``'s shifts: the wrist's variable in every slice, turned by each of the turns
        (kept per model structure)."""
        k = self.komo
        M = k._compile()
        key = (wrist, k.T, tuple(self.wrist_turns))
        shifts = M._wrist_shifts.get(key)
        if shifts is None:  # (writable, as the compiled solve's types want them; never written)
            shifts = M._wrist_shifts[key] = (np.arange(wrist, k.T * M.n, M.n), np.array(self.wrist_turns, dtype=float))
        return shifts

    def _wrist_turned(self, x0: np.ndarray, wrist: int, turn: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """x0 with the wrist joint turned by ``turn`` in every slice (within its limits)."""
        n, T = len(lo), self.komo.T
        x = x0.copy()
        x[wrist:T * n:n] = np.clip(x[wrist:T * n:n] + turn, lo[wrist], hi[wrist])
        return x

    def _inside_limits(self, x0: np.ndarray) -> np.ndarray | None:
        """x0 with every joint at least LIMIT_CLEARANCE inside its limits (a fixed end stays), as
        the solve started, or None where it is already."""
        inside = nlp.inside(x0, *self.komo.bounds(), self.LIMIT_CLEARANCE)
        return None if (inside == x0).all() else inside

    def _wrist_dof(self) -> int | None:
        """Index of the joint DOF that turns the (first) grasp's gripper (the last one above it), if any."""
        if not self.wrist_turns or not self._grippers:
            return None
        M = self.komo._compile()
        g = self.komo.C._joint_aliases.get(self._grippers[0], self._grippers[0])
        wrist = M._wrist_dofs.get(g, -1)  # (per structure)
        if wrist == -1:
            moving = M.anc_stack[0, M.index[g], :M.n].nonzero()[0]  # the DOFs that move it (a 1-D row)
            wrist = M._wrist_dofs[g] = int(moving[-1]) if moving.size else None
        return wrist

    @property
    def feasible(self) -> bool:
        return bool(self.ret is not None and self.ret.feasible)

    def report(self, print_out: bool = False) -> list[dict]:
        """Objectives with their violations, worst first (see ``KOMO.report``); ``print_out`` prints
        a table: each objective's summed and worst violation as the solver sees them (scaled),
        the worst in the feature's own unit, whether it is within the feasibility tolerance, its
        feature, frames and phase times, and the call that added it."""
        rep = self.komo.report()
        if print_out:
            print(f"  {'type':5s} {'scaled sum':>10s} {'worst':>10s} {'unscaled':>15s}  feasible  "
                  f"objective: feature[frames]@[times]  <- added by")
            for r in rep:
                raw = f"{r['max_unscaled']:.4g} {r['unit']}" if r["max_unscaled"] is not None else "-"
                print(f"  {r['type']:5s} {r['violation']:10.4g} {r['max']:10.4g} {raw:>15s}  "
                      f"{'yes' if r['feasible'] else 'NO':8s}  {r['name']}  <- {r['source']}")
            print(f"  (scaled: the solver's scale times the feature; feasible: the worst scaled value within "
                  f"{FEASIBILITY_TOLERANCE:g})")
        return rep

    def play(self, C: Config, duration: float = 1.0, *, frames: list | None = None) -> None:
        """Step ``C`` through the solution path (it ends at the last configuration); with ``frames``
        a list, a rendered image of each step is appended to it. ``duration`` is the seed's
        argument; headless there is nothing to wait for."""
        if self.path is None:
            raise InvalidArgumentError(f"{self.info or 'problem'} has not been solved")
        joints = self.komo._compile().active_names
        for q in self.komo.get_path(joints):
            C.set_joint_state(q, joints)
            if frames is not None:
                frames.append(C.view())

    def sub_motion(self, phase: int, fix_end: bool = True, homing_scale: float = 1e-2,
                   acceleration_scale: float = 1e-1, accumulated_collisions: bool = True,
                   quaternion_norms: bool = False) -> "ManipulationModelling":
        """A point-to-point motion problem for one phase of this (waypoint) problem; with ``fix_end``
        its last slice is the waypoint itself (see ``setup_point_to_point_motion``)."""
        C, q0, q1 = self.komo.get_sub_problem(phase)
        sub = ManipulationModelling(f"sub_motion_{phase}--{self.info}", options=self.options)
        sub.setup_point_to_point_motion(C, q1, homing_scale, acceleration_scale, accumulated_collisions,
                                        quaternion_norms=quaternion_norms, fix_end=fix_end)
        return sub

    def sub_rrt(self, phase: int, explicit_collision_pairs: Sequence[str] = ()):
        """A PathFinder (OMPL, certified edges) for one phase's sub-problem."""
        from planners.motion.rrt import PathFinder

        C, q0, q1 = self.komo.get_sub_problem(phase)
        return PathFinder(C, q0, q1, explicit_collision_pairs=list(explicit_collision_pairs) or None)
