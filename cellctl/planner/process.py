"""`cellctl planner --bundles DIR`: answer PLAN_REQUEST with PLAN_RESPONSE.

Every request gets a reply: a plan, or ok = false with the reason (no bundle for the food,
a frame that does not decode, an unknown rule, a target outside the trained masses, the
oracle not answering). Requests are queued by the LCM handler and served from the main
loop, so the oracle rules can wait for SIM_ORACLE_RESPONSE on the same bus.

A new bundle in DIR is picked up without a restart: the directory is checked every few
seconds, and on a message on PLANNER_RELOAD (a flood of them is coalesced: a burst of
RELOAD_BURST scans at once, then at most one per RELOAD_MIN_S, and one log line per
RELOAD_LOG_S).

Requests are bounded before any work: the bus refuses a PLAN_REQUEST longer than its
channel limit, the queue holds at most MAX_QUEUE requests and MAX_QUEUE_BYTES of frames,
food and rule names are checked in full before they are looked up or logged, and the
frame is decoded within its declared size (cellctl.vision.frames).
"""

from __future__ import annotations

import argparse
import collections
import logging
import re
import time
from pathlib import Path

import numpy as np
import torch

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.bus.refusals import clip
from cellctl.msgs import (
    device_health_t,
    grasp_result_t,
    oracle_request_t,
    oracle_response_t,
    plan_request_t,
    plan_response_t,
)
from cellctl.notify import SystemdNotifier, stop_on_signals
from cellctl.planner.bundles import BundleDirectory
from cellctl.planner.feedback import DEFAULT_GRASPS, ScaleFeedback
from cellctl.planner.planner import Plan, PlanError, Planner
from cellctl.vision.frames import FrameError, decode_frame

log = logging.getLogger("planner")

MAX_QUEUE = 16
MAX_QUEUE_BYTES = 128 * 1024 * 1024     # frames waiting in the queue, all together
RELOAD_BURST = 5                        # PLANNER_RELOAD: this many scans at once in RELOAD_LOG_S,
RELOAD_MIN_S = 1.0                      # then at most one scan a second
RELOAD_LOG_S = 10.0                     # and one log line per 10 s
FOOD_NAME = re.compile(r"[a-z0-9_\-]{1,40}")
MAX_RULE_CHARS = 32


def request_size(msg: plan_request_t) -> int:
    return len(msg.frame.rgb) + len(msg.frame.depth)


def request_problem(msg: plan_request_t) -> str:
    """Why a request's names cannot be served ('' when they can), checked before any
    lookup or log line uses them."""
    if not FOOD_NAME.fullmatch(msg.food or ""):
        return f"food {clip(msg.food, 40)!r} is not a food name (1 to 40 of a-z 0-9 _ -)"
    if not msg.rule or len(msg.rule) > MAX_RULE_CHARS:
        return f"rule {clip(msg.rule, MAX_RULE_CHARS)!r} is not a rule name"
    return ""


class BusOracle:
    """The simulator's oracle over SIM_ORACLE_REQUEST / SIM_ORACLE_RESPONSE, with a timeout."""

    def __init__(self, bus: Bus, timeout_s: float = 2.0) -> None:
        self.bus = bus
        self.timeout_s = timeout_s
        self._next_id = int(time.time() * 1000) % 1_000_000_000
        self._answers: dict[int, oracle_response_t] = {}
        bus.subscribe(ch.SIM_ORACLE_RESPONSE, oracle_response_t, self._on_response)

    def _on_response(self, channel: str, msg: oracle_response_t) -> None:
        self._answers[msg.request_id] = msg

    def __call__(self, pick_tray: int, x_mm: np.ndarray, y_mm: np.ndarray):
        self._next_id += 1
        req = oracle_request_t()
        req.utime = utime_now()
        req.request_id = self._next_id
        req.pick_tray = int(pick_tray)
        req.n = len(x_mm)
        req.x_mm = [float(v) for v in x_mm]
        req.y_mm = [float(v) for v in y_mm]
        self.bus.publish(ch.SIM_ORACLE_REQUEST, req)
        if not self.bus.spin_until(lambda: req.request_id in self._answers, self.timeout_s):
            raise TimeoutError(f"the simulator did not answer oracle request {req.request_id} "
                               f"within {self.timeout_s:.1f} s")
        msg = self._answers.pop(req.request_id)
        if msg.n != req.n:
            raise ValueError(f"the oracle answered {msg.n} points for {req.n}")
        return np.asarray(msg.expected_g, np.float64), np.asarray(msg.noise_std_g, np.float64)


def response_from_plan(request_id: int, plan: Plan, latency_ms: float) -> plan_response_t:
    msg = plan_response_t()
    msg.utime = utime_now()
    msg.request_id = request_id
    msg.ok = True
    msg.error = ""
    msg.u_px, msg.v_px = plan.u_px, plan.v_px
    msg.x_mm, msg.y_mm = plan.x_mm, plan.y_mm
    msg.predicted_g = plan.predicted_g
    msg.uncertainty = plan.uncertainty
    msg.uncertainty_kind = plan.uncertainty_kind
    msg.predicted_std_g = plan.predicted_std_g
    msg.p_success = plan.p_success
    msg.fallback = plan.fallback
    msg.n_candidates = plan.n_candidates
    msg.n_in_window = plan.n_in_window
    msg.outside_window = plan.outside_window
    msg.model_version = plan.model_version
    msg.latency_ms = latency_ms
    return msg


def error_response(request_id: int, error: str, model_version: str = "") -> plan_response_t:
    msg = plan_response_t()
    msg.utime = utime_now()
    msg.request_id = request_id
    msg.ok = False
    msg.error = error
    msg.uncertainty_kind = "none"
    msg.predicted_g = float("nan")
    msg.uncertainty = float("nan")
    msg.predicted_std_g = float("nan")
    msg.p_success = float("nan")
    msg.fallback = ""
    msg.model_version = model_version
    return msg


class PlannerService:
    """The planner process's work, callable step by step from tests."""

    def __init__(self, bus: Bus, bundles_dir: str | Path, oracle_timeout_s: float = 2.0,
                 watch_period_s: float = 2.0, dense: bool = True,
                 store_path: str | Path | None = None,
                 cell_path: str | Path | None = None,
                 feedback_grasps: int = DEFAULT_GRASPS) -> None:
        """feedback_grasps: the served grasps per food and tray behind the scale feedback
        (`cellctl.planner.feedback`; 0: off).
        cell_path: the cell.toml the controller runs with (default: packaged), for the
        grasp points' edge margin and the explore rule's gripper geometry."""
        from cellctl.config.cell import load_cell

        self.bus = bus
        self.directory = BundleDirectory(Path(bundles_dir))
        cell = load_cell(cell_path)
        self.planner = Planner(dense=dense, edge_margin_mm=cell.edge_margin_mm,
                               feedback=ScaleFeedback(feedback_grasps) if feedback_grasps > 0
                               else None)
        if store_path:   # the explore collection rule learns from the samples stored so far
            from cellctl.planner.explore import ExploreScorer, StoreFeed
            from cellctl.training.physics import geometry_from_config

            geo = geometry_from_config(cell=cell)
            self.planner.rule_scorers["explore"] = ExploreScorer(StoreFeed(store_path, geo), geo)
        self.oracle = BusOracle(bus, oracle_timeout_s)
        self.watch_period_s = watch_period_s
        self.heartbeat = Heartbeat(bus, "planner")
        self.queue: collections.deque[plan_request_t] = collections.deque()
        self.served = 0
        self.errors = 0
        self.dropped = 0
        self._reload = True
        self._last_scan = -RELOAD_MIN_S
        self._recent_scans: collections.deque[float] = collections.deque(maxlen=RELOAD_BURST)
        self.queued_bytes = 0
        self.reload_requests = 0
        self._reloads_unlogged = 0
        self._reload_logged_at = -RELOAD_LOG_S
        bus.subscribe(ch.PLAN_REQUEST, plan_request_t, self._on_request)
        bus.subscribe_raw(ch.PLANNER_RELOAD, self._on_reload)
        if self.planner.feedback is not None:
            bus.subscribe(ch.GRASP_RESULT, grasp_result_t, self._on_result)

    def _on_result(self, _channel: str, msg: grasp_result_t) -> None:
        """The scales' verdict on a grasp: counts for the feedback if it was our plan."""
        feedback = self.planner.feedback
        if feedback is not None and feedback.observe(msg.food, int(msg.pick_tray), msg.x_mm,
                                                     msg.y_mm, msg.measured_g, msg.spill):
            log.debug("scale feedback: %s (%s) weighed %.1f g", msg.food,
                      "ab"[int(msg.pick_tray)], msg.measured_g)

    def _on_request(self, channel: str, msg: plan_request_t) -> None:
        size = request_size(msg)
        if len(self.queue) >= MAX_QUEUE or self.queued_bytes + size > MAX_QUEUE_BYTES:
            self.dropped += 1
            self.bus.reject(channel, f"request {msg.request_id}: {len(self.queue)} requests "
                                     f"({self.queued_bytes >> 20} MB) already waiting; "
                                     "answered with an error", kind="planner busy")
            self.bus.publish(ch.PLAN_RESPONSE, error_response(
                msg.request_id, "planner busy: too many requests waiting"))
            return
        self.queue.append(msg)
        self.queued_bytes += size

    def _on_reload(self, channel: str, data: bytes) -> None:
        self._reload = True
        self.reload_requests += 1
        self._reloads_unlogged += 1
        self._log_reloads(channel)

    def _reload_allowed(self, now: float) -> bool:
        recent = self._recent_scans
        return (len(recent) < RELOAD_BURST or now - recent[0] >= RELOAD_LOG_S
                or now - recent[-1] >= RELOAD_MIN_S)

    def _log_reloads(self, channel: str = ch.PLANNER_RELOAD) -> None:
        now = time.monotonic()
        if self._reloads_unlogged and now - self._reload_logged_at >= RELOAD_LOG_S:
            n, self._reloads_unlogged = self._reloads_unlogged, 0
            self._reload_logged_at = now
            log.info("reload requested on %s%s", channel,
                     f" ({n} requests since the last line, coalesced)" if n > 1 else "")

    def reload(self) -> list[str]:
        changed = self.directory.scan()
        for food in changed:
            self.planner.set_bundle(self.directory.loaded[food])
        self._reload = False
        self._last_scan = time.monotonic()
        self._recent_scans.append(self._last_scan)
        self._update_health()
        return changed

    def _update_health(self) -> None:
        loaded = self.directory.loaded
        self.heartbeat.foods = sorted(loaded)
        if loaded:
            names = ", ".join(f"{f} ({b.version})" for f, b in sorted(loaded.items()))
            self.heartbeat.set(device_health_t.OK, f"serving {names}; {self.served} plans, "
                                                   f"{self.errors} refused")
        else:
            self.heartbeat.set(device_health_t.DEGRADED,
                               f"no model bundle in {self.directory.root}: only random and "
                               "oracle rules can be served")
        self.heartbeat.rx_ok = self.served
        self.heartbeat.rx_errors = self.errors

    def serve(self, msg: plan_request_t) -> plan_response_t:
        start = time.perf_counter()
        problem = request_problem(msg)
        if problem:
            self.errors += 1
            self.bus.reject(ch.PLAN_REQUEST, f"plan request {msg.request_id} refused: {problem}",
                            kind="bad names")
            return error_response(msg.request_id, f"cannot plan: {problem}")
        bundle = self.planner.bundles.get(msg.food)
        version = bundle.version if bundle is not None else ""
        try:
            frame = decode_frame(msg.frame)
            if msg.pick_tray not in (0, 1):
                raise PlanError(f"pick_tray {msg.pick_tray} is neither 0 (a) nor 1 (b)")
            plan = self.planner.plan(frame, np.asarray(msg.tray_corners_px, np.float64),
                                     msg.target_g, msg.rule, window_g=msg.window_g,
                                     stride_px=int(msg.stride_px), food=msg.food,
                                     pick_tray=int(msg.pick_tray), oracle=self.oracle,
                                     tolerance_pct=msg.tolerance_pct)
        except (FrameError, PlanError) as exc:
            self.errors += 1
            kind = "bad frame" if isinstance(exc, FrameError) else "cannot plan"
            # through the bus's refusal log: the first of each kind at once, a flood summarised
            self.bus.reject(ch.PLAN_REQUEST, f"plan request {msg.request_id} ({msg.food}, "
                                             f"{msg.rule}, {msg.target_g:.1f} g) refused: "
                                             f"{kind}: {clip(str(exc), 300)}", kind=kind)
            return error_response(msg.request_id, f"{kind}: {exc}", version)
        except Exception as exc:  # a bug must still get an answer, and must not stop the loop
            self.errors += 1
            log.exception("plan request %d failed", msg.request_id)
            return error_response(msg.request_id, f"planner error: {exc}", version)
        latency = (time.perf_counter() - start) * 1e3
        self.served += 1
        log.info("plan %d: %s for %.1f g at (%.0f, %.0f) mm, predicted %.1f g, %d of %d "
                 "candidates in the window%s%s, %.0f ms", msg.request_id, msg.rule,
                 msg.target_g, plan.x_mm, plan.y_mm, plan.predicted_g, plan.n_in_window,
                 plan.n_candidates, " (none: closest chosen)" if plan.outside_window else "",
                 f", {plan.feedback}" if plan.feedback else "", latency)
        if plan.fallback:
            log.warning("plan %d (%s, %.1f g): %s", msg.request_id, msg.rule, msg.target_g,
                        plan.fallback)
        return response_from_plan(msg.request_id, plan, latency)

    def step(self, timeout_s: float = 0.05) -> int:
        """Dispatch messages, answer queued requests, reload when due; returns answers sent."""
        self.bus.drain(timeout_s)
        now = time.monotonic()
        since_scan = now - self._last_scan
        if (self._reload and self._reload_allowed(now)) or (
                since_scan >= self.watch_period_s and self.directory.changed()):
            self.reload()
        self._log_reloads()
        answered = 0
        while self.queue:
            msg = self.queue.popleft()
            self.queued_bytes -= request_size(msg)
            self.bus.publish(ch.PLAN_RESPONSE, self.serve(msg))
            answered += 1
        if answered:
            self._update_health()
        self.heartbeat.tick()
        return answered


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bundles", required=True, help="directory of model bundles")
    parser.add_argument("--url", default=None, help="LCM URL (default: LCM_DEFAULT_URL)")
    parser.add_argument("--oracle-timeout", type=float, default=2.0)
    parser.add_argument("--store", default=None,
                        help="the sample store (SQLite), read by the explore collection rule")
    parser.add_argument("--cell", default=None,
                        help="cell.toml, as the controller's --cell (default: packaged)")
    parser.add_argument("--feedback-grasps", type=int, default=DEFAULT_GRASPS,
                        help="served grasps per food and tray whose weighed masses correct the "
                             "p-success predictions (0: off)")
    parser.add_argument("--per-patch", action="store_true",
                        help="score per patch instead of densely (slow; for comparison)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, args.threads))
    bus = Bus(args.url)
    service = PlannerService(bus, args.bundles, args.oracle_timeout, dense=not args.per_patch,
                             store_path=args.store, cell_path=args.cell,
                             feedback_grasps=max(0, args.feedback_grasps))
    notifier = SystemdNotifier()
    stop = stop_on_signals("planner")
    service.reload()
    foods = ", ".join(sorted(service.directory.loaded)) or "no food yet"
    notifier.ready(f"serving {foods}")
    log.info("planner ready on %s, bundles from %s (%s)", bus.url or "the LCM default",
             args.bundles, foods)
    while not stop.is_set():
        service.step(0.1)
        notifier.watchdog()
    notifier.stopping()
    log.info("planner stopped after %d plans (%d refused)", service.served, service.errors)
    return 0
