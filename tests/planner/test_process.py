"""The planner process over the bus: plans, error replies, reload, oracle, heartbeat."""

from __future__ import annotations

import numpy as np
import pytest
from planner_fixtures import TRAY_A, saved

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.msgs import (
    device_health_t,
    oracle_request_t,
    oracle_response_t,
    plan_request_t,
    plan_response_t,
)
from cellctl.planner.process import PlannerService
from cellctl.vision.frames import encode_frame


@pytest.fixture
def bus():
    return Bus("memq://")


@pytest.fixture
def encoded(frame):
    return encode_frame(frame)


def request(encoded, request_id=1, rule="ee", food="coffee", target=22.0):
    msg = plan_request_t()
    msg.request_id = request_id
    msg.food = food
    msg.rule = rule
    msg.target_g = target
    msg.window_g = 0.5
    msg.stride_px = 0
    msg.pick_tray = 0
    msg.tray_corners_px = TRAY_A.tolist()
    msg.frame = encoded
    return msg


class Replies:
    def __init__(self, bus: Bus) -> None:
        self.got: dict[int, plan_response_t] = {}
        bus.subscribe(ch.PLAN_RESPONSE, plan_response_t, self.on)

    def on(self, channel, msg):
        self.got[msg.request_id] = msg


def ask(bus, service, replies, msg) -> plan_response_t:
    bus.publish(ch.PLAN_REQUEST, msg)
    for _ in range(20):
        service.step(0.01)
        bus.drain()
        if msg.request_id in replies.got:
            return replies.got[msg.request_id]
    raise AssertionError(f"no reply to request {msg.request_id}")


def test_plans_and_clear_error_replies(bus, bundle_dir, encoded):
    service = PlannerService(bus, bundle_dir)
    replies = Replies(bus)
    ok = ask(bus, service, replies, request(encoded, 1))
    assert ok.ok and ok.error == "" and ok.n_candidates == 900
    assert ok.model_version == "coffee-test" and ok.uncertainty_kind == "ee"
    assert ok.latency_ms > 0 and 95 <= ok.u_px <= 628
    for rid, kwargs, words in [(2, {"rule": "best"}, "unknown rule"),
                               (3, {"food": "rice"}, "no model bundle for food 'rice'"),
                               (4, {"target": 90.0}, "outside")]:
        reply = ask(bus, service, replies, request(encoded, rid, **kwargs))
        assert not reply.ok and words in reply.error
    broken = request(encoded, 5)
    broken.frame.width = -3
    reply = ask(bus, service, replies, broken)
    assert not reply.ok and reply.error.startswith("bad frame")
    assert service.errors == 4 and service.served == 1


def test_garbage_on_the_request_channel_is_counted_not_fatal(bus, bundle_dir, encoded):
    service = PlannerService(bus, bundle_dir)
    replies = Replies(bus)
    bus.publish_raw(ch.PLAN_REQUEST, b"\x00garbage")
    service.step(0.01)
    assert bus.rejected == 1
    assert ask(bus, service, replies, request(encoded, 9)).ok


def test_a_new_bundle_is_served_after_a_reload_without_restart(bus, bundle_dir, encoded):
    service = PlannerService(bus, bundle_dir, watch_period_s=3600)
    replies = Replies(bus)
    assert ask(bus, service, replies, request(encoded, 1)).model_version == "coffee-test"
    saved(bundle_dir / "coffee-2", version="coffee-new", seed=9)
    bus.publish_raw(ch.PLANNER_RELOAD, b"")
    assert ask(bus, service, replies, request(encoded, 2)).model_version == "coffee-new"
    # a broken bundle is reported and does not replace the working one
    (bundle_dir / "coffee-3").mkdir()
    (bundle_dir / "coffee-3" / "bundle.json").write_text("{")
    bus.publish_raw(ch.PLANNER_RELOAD, b"")
    assert ask(bus, service, replies, request(encoded, 3)).model_version == "coffee-new"
    assert service.directory.errors >= 1


def test_oracle_rules_ask_the_simulator_and_time_out_clearly(bus, tmp_path, encoded):
    service = PlannerService(bus, tmp_path, oracle_timeout_s=0.3)
    replies = Replies(bus)
    reply = ask(bus, service, replies, request(encoded, 1, rule="oracle", target=25.0))
    assert not reply.ok and "did not answer" in reply.error

    def sim(channel, msg: oracle_request_t):
        out = oracle_response_t()
        out.request_id = msg.request_id
        out.n = msg.n
        x = np.asarray(msg.x_mm)
        out.expected_g = list(10.0 + 0.05 * (x - 60.0))
        out.noise_std_g = [0.2] * msg.n
        out.surface_z_mm = [50.0] * msg.n
        bus.publish(ch.SIM_ORACLE_RESPONSE, out)

    bus.subscribe(ch.SIM_ORACLE_REQUEST, oracle_request_t, sim)
    reply = ask(bus, service, replies, request(encoded, 2, rule="oracle-u", target=25.0))
    assert reply.ok and reply.uncertainty_kind == "oracle"
    assert abs(10.0 + 0.05 * (reply.x_mm - 60.0) - 25.0) <= 0.5


def test_heartbeat_says_what_is_served(bus, bundle_dir):
    beats = []
    bus.subscribe(ch.health("planner"), device_health_t, lambda c, m: beats.append(m))
    service = PlannerService(bus, bundle_dir)
    service.step(0.01)
    bus.drain()
    assert beats and beats[-1].status == device_health_t.OK
    assert "coffee (coffee-test)" in beats[-1].message


def test_the_cell_file_sets_the_grasp_points_edge_margin(bus, bundle_dir, tmp_path):
    # --cell: the planner keeps its candidates as far from the walls as the site's cell.toml
    # says, the margin the controller's own random points keep
    from cellctl.config.cell import DEFAULT_CELL

    site = tmp_path / "cell.toml"
    site.write_text(DEFAULT_CELL.read_text().replace("edge_margin_mm = 35.0",
                                                     "edge_margin_mm = 42.5"))
    assert PlannerService(bus, bundle_dir, cell_path=site).planner.edge_margin_mm == 42.5
    assert PlannerService(bus, bundle_dir).planner.edge_margin_mm == 35.0
