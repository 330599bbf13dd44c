"""Vision node: pairs the camera frames, runs the detectors and triangulation, serves calibration and
surface reconstruction on `vision/rpc`, and keeps the calibration on `vision/calibration`.

It sees only pixels and ASAP poses; in lockstep every frame pair gets a result (valid or with its reason),
which is what lets the controller wait for it. In real time a pair more than two frame periods behind
the newest frames to arrive is dropped unprocessed and counted (stats "frames_dropped").
"""
from __future__ import annotations

import argparse
import logging
import os
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from protocol import messages as m
from services.geometry.camera import triangulate
from services.node import Node, serve
from services.vision.burns import BurnWatch
from services.vision.pipeline import (POSE_MEAN_HALF_NS, FramePairs, FramePipeline, VisionHistory, failed_pair,
                                      mean_pose)

log = logging.getLogger("micron.vision")
DRAIN_TIMEOUT_S = 5.0
FRAME_KEEP_NS = 66_800_000   # two frame periods: the controller's vision_stale_after_s


class VisionNode:
    def __init__(self, node: Node, calibration_file: str | None):
        self.node = node
        self.pipeline = FramePipeline()
        self.history = VisionHistory()
        self.pairs = FramePairs()
        self.poses: deque = deque(maxlen=200)     # recent (stamp_ns, p_mm, q_xyzw)
        self.awaiting_mean: deque = deque()       # frame stamps whose pose-mean window is still open
        self.waiting: deque = deque()             # frame pairs whose pose has not arrived yet
        self.last_stamp = -1
        self.calibration: m.Calibration | None = None
        self.surface: m.Surface | None = None
        self.next_id = 1
        self.drain_timeout_s = DRAIN_TIMEOUT_S    # 0 where nothing more can come before an answer (offline)
        self.calibration_path = ""    # where the last computed calibration is saved (and re-saved when refined)
        # In real time a frame more than FRAME_KEEP_NS behind the last of its camera to arrive (vision
        # slower than the cameras, or starved of CPU) is dropped with its pair: its result would reach
        # the controller stale (vision_stale), behind every newer one. Lockstep frames are each
        # processed: the controller waits for every result.
        self.realtime = False                     # the clock of the last pose
        self.dropped: deque = deque(maxlen=64)    # seqs of triggers dropped: their partner frame goes too
        for side in ("left", "right"):
            node.subscribe(f"device/camera/{side}", lambda f, s=side: self.on_frame(f, s),
                           droppable=lambda f: f.stamp_ns if self.realtime else None, keep_ns=FRAME_KEEP_NS,
                           superseded=self.on_dropped)
        node.subscribe("device/asap/pose", self.on_pose)
        self.burns = BurnWatch()          # shots whose burn is still to be found in the frames
        self.shots: deque = deque()       # laser events not yet located in the frames
        node.subscribe("device/laser/event", self.on_laser_event)
        node.queryable("vision/rpc", self.on_request)
        node.liveliness_token("lockstep/vision")
        if calibration_file:
            self.load(calibration_file)

    # ------------------------------------------------------------ frames
    def on_pose(self, pose: m.AsapPose) -> None:
        if pose.stamp_ns < self.last_stamp:
            self.reset()
        self.last_stamp = pose.stamp_ns
        self.realtime = not pose.lockstep
        self.poses.append((pose.stamp_ns, pose.platform_p_mm, pose.platform_q_xyzw))
        while self.awaiting_mean and self.awaiting_mean[0] + POSE_MEAN_HALF_NS <= pose.stamp_ns:
            stamp = self.awaiting_mean.popleft()
            mean = mean_pose(self.poses, stamp)
            if mean is not None:
                self.history.set_mean_pose(stamp, mean)
        while self.waiting and self.waiting[0][0].stamp_ns <= pose.stamp_ns:
            self.process(*self.waiting.popleft())

    def on_laser_event(self, ev: m.LaserEvent) -> None:
        """A pulse: its burn is looked for once a frame after it is processed (burns_seen)."""
        if ev.fired:
            self.shots.append(ev)

    def _locate_shots(self, stamp_ns: int) -> None:
        """Each pulse before this frame, where the aiming beam was at the last valid frame before it. Done
        by stamps once the frames up to the pulse are all in the history, so how late its event arrived
        does not change where its burn is looked for (one seed, one session)."""
        while self.shots and self.shots[0].stamp_ns < stamp_ns:
            ev = self.shots.popleft()
            at = next(((r.beam_left_px, r.beam_right_px) for s, r, _ in reversed(self.history.items)
                       if s <= ev.stamp_ns and r.beam_valid), None)
            if at is None:
                self.node.stats["burns_unlocated"] = self.node.stats.get("burns_unlocated", 0) + 1
            else:
                self.burns.shot(ev.target_id, ev.burn_id, ev.stamp_ns, ev.pulse_ns, *at)

    def burns_seen(self, stamp_ns: int, images, res) -> list:
        self._locate_shots(stamp_ns)
        if not self.burns.pending or not self.pipeline.calibrated:
            return []
        grey = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img in images]
        given_up = self.burns.given_up
        out = []
        for shot, pl, pr in self.burns.look(stamp_ns, grey[0], grey[1], res.beam_left_px, res.beam_right_px):
            X = triangulate(self.pipeline.M_left, self.pipeline.M_right, pl, pr)[0]
            out.append(m.BurnSeen(target_id=shot.target_id, burn_id=shot.burn_id, shot_stamp_ns=shot.stamp_ns,
                                  burn_mm=X, left_px=pl, right_px=pr))
        self.node.stats["burns_seen"] = self.node.stats.get("burns_seen", 0) + len(out)
        if self.burns.given_up > given_up:
            self.node.stats["burns_not_seen"] = self.burns.given_up
        return out

    def reset(self) -> None:
        """The device clock went back (a simulator reset): the old run's samples are not this run's."""
        self.burns.clear()
        self.shots.clear()
        self.history = VisionHistory()
        self.waiting.clear()
        self.awaiting_mean.clear()
        self.pairs.clear()
        self.dropped.clear()
        self.poses.clear()
        self.pipeline.forget()

    def on_dropped(self, frame: m.CameraFrame) -> None:
        """A real-time frame too far behind: its trigger gets no result."""
        if frame.seq not in self.dropped:
            self.dropped.append(frame.seq)
            self.pairs.discard(frame.seq)
            self.node.stats["frames_dropped"] = self.node.stats.get("frames_dropped", 0) + 1

    def on_frame(self, frame: m.CameraFrame, side: str) -> None:
        if frame.seq in self.dropped:
            return          # its partner was dropped
        pair = self.pairs.add(frame, side)
        if pair is None:
            return
        left, right = pair
        if self.last_stamp >= left.stamp_ns:
            self.process(left, right)
        else:
            # the pose of this trigger has not come yet (the two keys travel separately): the pair
            # waits for it, so calibration pairs each frame with its own pose whatever the timing
            self.waiting.append((left, right))

    def pose_at(self, stamp_ns: int):
        for stamp, p, q in reversed(self.poses):
            if stamp <= stamp_ns:
                return (p, Rotation.from_quat(q).as_matrix()) if stamp_ns - stamp <= 2_000_000 else None
        return None

    def process(self, left: m.CameraFrame, right: m.CameraFrame) -> None:
        t0 = time.perf_counter_ns()
        images = None
        try:
            images = (left.image(), right.image())     # decoded once: the detectors and the burns' search
            res = self.pipeline.process(*images)
        except Exception as exc:
            # Every frame pair gets an answer (the controller waits for it); a failure is an invalid
            # beam, so nothing fires on it, and it is counted and logged.
            self.node.stats["processing_errors"] = self.node.stats.get("processing_errors", 0) + 1
            self.node.last_error = f"frame {left.seq}: {type(exc).__name__}: {exc}"
            if self.node.stats["processing_errors"] <= 5:
                log.exception("vision: frame pair %d failed", left.seq)
            res = failed_pair()
        elapsed = time.perf_counter_ns() - t0
        self.history.add(left.stamp_ns, res, self.pose_at(left.stamp_ns))
        self.awaiting_mean.append(left.stamp_ns)
        try:
            burns = self.burns_seen(left.stamp_ns, images, res) if images is not None else []
        except Exception as exc:      # a burn not found is a burn not learnt from: never the frame's result
            self.node.stats["burn_errors"] = self.node.stats.get("burn_errors", 0) + 1
            self.node.last_error = f"frame {left.seq}: burns: {type(exc).__name__}: {exc}"
            burns = []
        z2, z3 = np.zeros(2), np.zeros(3)
        self.node.publish("vision/result", m.VisionResult(
            stamp_ns=left.stamp_ns, seq=left.seq,
            beam_left_px=res.beam_left_px if res.beam_left_px is not None else z2,
            beam_right_px=res.beam_right_px if res.beam_right_px is not None else z2,
            beam_valid=res.beam_valid, beam_reason=res.beam_reason,
            beam_mm=res.beam_mm if res.beam_mm is not None else z3,
            tip_left_px=res.tip_left_px if res.tip_left_px is not None else z2,
            tip_right_px=res.tip_right_px if res.tip_right_px is not None else z2,
            tip_valid=res.tip_valid, tip_mm=res.tip_mm if res.tip_mm is not None else z3,
            calibrated=self.pipeline.calibrated, processing_ns=elapsed, burns=burns))
        self.node.stats["frames"] = self.node.stats.get("frames", 0) + 1
        self.node.stats["last_processing_ms"] = elapsed / 1e6

    # ------------------------------------------------------------ requests
    def drain_until(self, end_ns: int) -> None:
        """Process frames up to `end_ns`, and the poses that close their pose means, before answering about
        that window: otherwise what the answer is built from depends on how far the machine's load let the
        inbox run (a frame with its instantaneous pose instead of its mean, or a frame missing).

        The window is closed by the first processed frame stamped at or after `end_ns`: the device goes on
        triggering after a program ends, and a trigger can fall on `end_ns` itself (the calibration scan's
        last one does), so "a frame within one period of the end" answered before that last frame
        whenever load delayed it: 74 samples in one run of a seed, 75 in another."""
        deadline = time.monotonic() + self.drain_timeout_s

        def pending() -> bool:
            return (self.history.last_stamp_ns < end_ns
                    or bool(self.awaiting_mean and self.awaiting_mean[0] <= end_ns))

        while pending() and time.monotonic() < deadline:
            item = self.node.next_event(0.05)
            if item is not None:
                self.node.dispatch(item)

    def on_request(self, req: m.VisionRequest) -> m.VisionReply:
        try:
            if req.action == "calibrate":
                self.drain_until(req.end_ns)
                cal, report = self.history.calibrate(req.start_ns, req.end_ns, self.next_id, req.algorithm)
                self.next_id += 1
                self.set_calibration(cal)
                self.calibration_path = req.path
                self.save_calibration()
                return m.VisionReply(ok=True, error="", calibration=cal, surface=None, report=report)
            if req.action == "reconstruct":
                self.drain_until(req.end_ns)
                surf, report = self.history.reconstruct(req.start_ns, req.end_ns, self.pipeline, self.next_id,
                                                        req.algorithm)
                self.next_id += 1
                cal = None
                if report.get("matrices_refined"):
                    # refined matrices: a new calibration id, published before the surface made with them
                    cal = self.history.to_message(self.history.last_calibration, self.next_id)
                    self.next_id += 1
                    self.set_calibration(cal)
                    self.save_calibration()
                self.surface = surf
                self.node.publish("vision/surface", surf)
                return m.VisionReply(ok=True, error="", calibration=cal, surface=surf, report=report)
            if req.action == "load_calibration":
                cal = self.load(req.path, req.algorithm)
                return m.VisionReply(ok=True, error="", calibration=cal, surface=None,
                                     report={"loaded_from": req.path, "algorithm": self.history.last_calibration.algorithm})
            return m.VisionReply(ok=True, error="", calibration=self.calibration, surface=self.surface, report={})
        except (ValueError, OSError, KeyError, TypeError) as exc:   # a window short of samples, a bad file
            log.warning("vision: %s failed: %s", req.action, exc)
            return m.VisionReply(ok=False, error=f"{req.action}: {exc}", calibration=None, surface=None, report={})

    def save_calibration(self) -> None:
        if self.calibration_path and self.history.last_calibration is not None:
            Path(self.calibration_path).parent.mkdir(parents=True, exist_ok=True)
            self.history.last_calibration.save(self.calibration_path)

    def set_calibration(self, cal: m.Calibration) -> None:
        self.calibration = cal
        self.pipeline.set_calibration(cal.M_left, cal.M_right, cal.tip_offset_mm)
        self.node.publish("vision/calibration", cal)

    def load(self, path: str, algorithm: str = "") -> m.Calibration:
        from services.vision.calibrate import CalibrationResult
        res = CalibrationResult.load(path)
        if algorithm and res.algorithm != algorithm:
            raise ValueError(f"{path} was made by the {res.algorithm} pipeline, this session runs {algorithm}")
        # what the frames are read with from now on (the image lag among it); it has no tip samples to
        # refine its matrices with, and a saved session's were refined already
        self.history.last_calibration = res
        self.history.calibration_points = None
        cal = self.history.to_message(res, self.next_id)
        self.next_id += 1
        self.set_calibration(cal)
        log.info("vision: loaded calibration %s", path)
        return cal

    def republish(self) -> None:
        # a restarted controller or tracker picks the calibration up within a second
        if self.calibration is not None:
            self.node.publish("vision/calibration", self.calibration)
        if self.surface is not None:
            self.node.publish("vision/surface", self.surface)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="micron service vision")
    p.add_argument("--calibration", default=os.environ.get("MICRON_CALIBRATION"),
                   help="load this calibration.json instead of waiting for a calibration run")
    args = p.parse_args(argv)
    # ~1 ms of OpenCV work per image in many small calls: the thread pool's hand-offs cost more
    # than they save (orchestrator.bench.vision_bench: 2.5-2.6 ms per pair on one thread, 2.8-3.0 ms and half
    # as much CPU again on two, on the 2-core machine)
    cv2.setNumThreads(1)
    node = Node("vision")
    vision = VisionNode(node, args.calibration)
    return serve(node, lambda n: n.run(on_idle=vision.republish, idle_s=1.0))
