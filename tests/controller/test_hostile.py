"""The controller under hostile and clumsy input (issue 14): orders that mean something,
cancel, a queue that survives a restart, a replay-state flood that leaves the cell's
state rate alone, refusals that are never silent, a pause longer than state_max_s, and
a sample commit that never blocks the tick."""

from __future__ import annotations

import dataclasses
import json
import logging
import threading

import pytest

from cellctl.bus import channels as ch
from cellctl.controller.auth import MAX_SENDERS
from cellctl.controller.config import load_controller
from cellctl.controller.context import Order
from cellctl.controller.orders import OrderFile
from cellctl.mocks.rig import with_config
from cellctl.msgs import cell_command_t, device_health_t

# ---------------------------------------------------------------- orders


def _last(rig) -> str:
    rig.run_for(0.1)
    return rig.bus.last_rejection


@pytest.mark.parametrize("overrides, words", [
    ({"food": "unobtainium"}, "unknown food 'unobtainium'"),
    ({"food": "coffee\n"}, "not a food profile name"),
    ({"order_id": "o1\n"}, "order_id must be"),
    ({"target_g": 5e-324}, "below 5 g"),
    ({"target_g": 4.9}, "below 5 g"),
    ({"target_g": 60.0}, "gripper holds 140 cm3 at 0.4 g/cm3"),   # coffee: 56 g a grasp
])
def test_orders_that_mean_nothing_are_refused(make_rig, overrides, words):
    rig = make_rig()
    rig.order(**overrides)
    assert words in _last(rig)
    assert not rig.controller.cell.orders


def test_rice_may_ask_for_more_than_coffee(make_rig):
    rig = make_rig()
    rig.order(food="rice", target_g=60.0, rule="random")       # 140 cm3 x 0.88 g/cm3
    rig.run_for(0.1)
    assert [o.food for o in rig.controller.cell.orders] == ["rice"]


def test_a_site_food_profile_is_known(make_rig, tmp_path):
    from importlib import resources

    foods = tmp_path / "foods"
    foods.mkdir()
    text = (resources.files("cellctl") / "foods" / "coffee.toml").read_text()
    (foods / "kale-chips.toml").write_text(text.replace('name = "coffee"', 'name = "kale-chips"'))
    rig = make_rig(config=with_config(load_controller(), foods_dir=str(foods)))
    rig.order(food="kale-chips", rule="random")
    rig.order(order_id="o2", food="kale")
    rig.run_for(0.1)
    assert [o.food for o in rig.controller.cell.orders] == ["kale-chips"]
    assert "unknown food 'kale'" in rig.bus.last_rejection


def test_model_rules_need_a_bundle_the_planner_reports(make_rig):
    rig = make_rig()
    rig.order(order_id="before", rule="ee")      # planner not heard yet: it checks when it plans
    health = device_health_t()
    health.process = "planner"
    health.foods = ["rice"]
    health.n_foods = 1
    rig.bus.publish(ch.health("planner"), health)
    rig.run_for(0.1)
    rig.order(order_id="coffee-ee", rule="ee")
    assert "needs a model bundle for coffee" in _last(rig)
    rig.order(order_id="coffee-oracle", rule="oracle")         # needs no model
    rig.order(order_id="rice-ee", rule="ee", food="rice", target_g=40.0)
    rig.run_for(0.1)
    assert [o.order_id for o in rig.controller.cell.orders] == ["before", "coffee-oracle",
                                                                 "rice-ee"]


# ---------------------------------------------------------------- cancel and restart


def _cancel(rig, order_id: str) -> None:
    rig.command(cell_command_t.CANCEL, order_id=order_id)
    rig.run_for(0.1)


def test_cancel_drops_a_queued_order_and_refuses_what_is_not_queued(make_rig):
    rig = make_rig()
    rig.order(order_id="a")
    rig.order(order_id="b")
    rig.run_for(0.1)
    _cancel(rig, "b")
    assert [o.order_id for o in rig.controller.cell.orders] == ["a"]
    _cancel(rig, "nope")
    assert "no order 'nope' is queued" in rig.bus.last_rejection
    _cancel(rig, "a\n")
    assert "not an order id" in rig.bus.last_rejection
    assert rig.transitions() == ["IDLE"]


def test_cancel_while_serving_ends_the_order_after_the_grasp_in_flight(make_rig):
    rig = make_rig()
    rig.order(order_id="long", count=5)
    rig.run_for(0.1)
    rig.start("serve")
    assert rig.run_until(lambda: rig.state == "PICK", 60)
    _cancel(rig, "long")
    assert rig.run_until(lambda: rig.state == "IDLE", 60)
    assert len(rig.results) == 1 and not rig.controller.cell.orders


def test_the_queue_survives_a_restart_and_waits_for_start(make_rig, caplog):
    rig = make_rig()
    for name in ("o1", "o2", "o3"):
        rig.order(order_id=name)
    rig.run_for(0.1)
    assert rig.controller.flush()
    with caplog.at_level(logging.INFO, logger="controller"):
        again = make_rig(state_dir=rig.tmp / "state")
    assert [o.order_id for o in again.controller.cell.orders] == ["o1", "o2", "o3"]
    assert "restored 3 queued orders" in caplog.text and "waiting for START" in caplog.text
    again.run_for(2.0)
    assert again.transitions() == ["IDLE"]                     # nothing moves by itself
    _cancel(again, "o2")
    _cancel(again, "o3")
    again.start("serve")
    assert again.run_until(lambda: again.state == "IDLE" and again.results, 60)
    assert [r.order_id for r in again.results] == ["o1"]
    assert again.controller.flush()
    third = make_rig(state_dir=rig.tmp / "state")
    assert not third.controller.cell.orders                    # served and cancelled: gone


def test_a_new_order_goes_to_disk_at_once_and_progress_within_the_save_period(tmp_path):
    """What the controller logged as queued is not lost in a crash a moment later: a new
    order skips the writer's coalescing period, a grasp done waits it out."""
    orders = OrderFile(tmp_path / "orders.json")
    orders.writer.period_s = 3600.0          # a period no test waits out
    first = Order("o1", "coffee", 22.0, 3, 10.0, "baseline", 3)
    orders.note([first])                    # the first write after a quiet period: at once
    assert orders.flush(5.0)
    orders.note([dataclasses.replace(first, remaining=2, done=1)])     # progress: waits
    assert not orders.flush(0.3)
    second = Order("o2", "rice", 40.0, 1, 5.0, "p-success", 1)
    orders.note([dataclasses.replace(first, remaining=2, done=1), second])     # new: at once
    assert orders.flush(5.0)
    saved = json.loads((tmp_path / "orders.json").read_text())["orders"]
    assert [(o["order_id"], o["remaining"]) for o in saved] == [("o1", 2), ("o2", 1)]
    orders.close()


# ---------------------------------------------------------------- floods


def test_a_replay_state_flood_leaves_cell_state_at_its_rate(make_rig):
    rig = make_rig()
    n = 0

    def window(flood: bool) -> int:
        """CELL_STATE messages in 5 s of cell time, with or without the flood."""
        nonlocal n
        t0 = rig.clock.utime()
        for _ in range(250):
            if flood:
                big = rig.command(cell_command_t.STOP, sender="x" * (1 << 20))  # refused unread
                assert len(big.encode()) > 64 * 1024
                rig.command(cell_command_t.STOP, sender="y" * 65)             # too long
                for _ in range(4):                                             # many senders
                    n += 1
                    rig.command(cell_command_t.STOP, sender=f"flood-{n}")
                rig.bus.publish_raw(ch.CELL_COMMAND, b"\x00junk")
            rig.step()
        rig.bus.drain()
        t1 = rig.clock.utime()
        return len([s for s in rig.states if t0 <= s.utime < t1])

    quiet = window(flood=False)
    flooded = window(flood=True)
    assert quiet >= 0.8 * rig.config.state_hz * 5.0
    assert abs(flooded - quiet) <= 1
    guard = rig.controller.guard
    assert len(guard.entries) <= MAX_SENDERS
    assert guard.flush()
    assert (rig.tmp / "state" / "replay.json").stat().st_size < 64 * 1024
    refusals = rig.states[-1].refusals
    assert "too large" in refusals and "bad sender id" in refusals
    assert "bad fingerprint" in refusals


def test_a_forged_start_after_junk_is_logged_at_once(make_rig, caplog):
    rig = make_rig(key="site-key")
    for _ in range(30):
        rig.bus.publish_raw(ch.CELL_COMMAND, b"\x01junk")
    rig.run_for(0.1)
    with caplog.at_level(logging.WARNING, logger="bus"):
        rig.command(cell_command_t.START, "collect", 1, signature="f" * 64)
        rig.run_for(0.1)
    assert "bad signature" in caplog.text and "START" in caplog.text
    assert rig.state == "IDLE"


# ---------------------------------------------------------------- controller fixes


def test_a_pause_longer_than_state_max_s_stays_paused(make_rig):
    rig = make_rig(config=with_config(load_controller(), timeouts__state_max_s=5.0))
    rig.start("collect", 2)
    rig.step()
    rig.command(cell_command_t.PAUSE)                          # at home after this cycle
    assert rig.run_until(lambda: rig.state == "PAUSED", 60)
    rig.run_for(15.0)                                          # three times state_max_s
    assert rig.state == "PAUSED"
    rig.command(cell_command_t.RESUME)
    assert rig.run_until(lambda: rig.state == "IDLE", 60)
    assert len(rig.results) == 2 and "FAULT" not in rig.transitions()


def test_weigh_waits_for_the_commit_without_blocking_the_tick(make_rig, monkeypatch):
    from cellctl.data import store as store_mod

    gate = threading.Event()
    real_add = store_mod.SampleStore.add

    def slow_add(self, sample):
        gate.wait(30)
        return real_add(self, sample)

    monkeypatch.setattr(store_mod.SampleStore, "add", slow_add)
    rig = make_rig()
    rig.controller.cell.sync_commits = False                   # as with the real clock
    rig.start("collect", 1)
    assert rig.run_until(lambda: rig.state == "WEIGH", 60)
    work = rig.controller.fsm.works["WEIGH"]
    assert rig.run_until(lambda: work.pending is not None, 30)
    before = len(rig.states)
    rig.run_for(2.0)                                           # the disk is stuck
    assert rig.state == "WEIGH" and not rig.results
    assert len(rig.states) - before >= 9                       # still 5 Hz
    assert rig.controller.cell.samples_stored == 0
    gate.set()
    assert rig.run_until(lambda: rig.state == "IDLE", 60)
    assert len(rig.results) == 1 and rig.controller.cell.samples_stored == 1
