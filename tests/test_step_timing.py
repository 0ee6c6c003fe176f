"""Step timing: the histogram's percentiles and extremes, chunk-independent folding, and real runs that time
a controller's step: one stalled step found with its time, the figure, the per-step series."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.cli import main
from cosim.engine import timing
from cosim.engine.beacon import Beacon
from cosim.engine.master import _Block
from cosim.engine.timing import CHUNK, EDGES_NS, StepTimes, bin_of

STEP_RATIO = 10 ** (1 / 40)  # one bin of the histogram

durations = st.lists(st.integers(min_value=0, max_value=10 ** 10), min_size=1, max_size=3 * CHUNK)


def fill(times: StepTimes, ns: list[int], cuts: list[int]) -> None:
    """Fold `ns` as every channel's durations, in chunks ending at `cuts`, through both halves of the buffer."""
    k = 0
    for i, end in enumerate([*sorted(set(c for c in cuts if 0 < c < len(ns))), len(ns)]):
        while k < end:
            n = min(end - k, CHUNK)
            half = i % 2
            times.buffer[:, half * CHUNK:half * CHUNK + n] = ns[k:k + n]
            times.fold(n, k, 0.0, 0.001, half)
            k += n


def nearest_rank(ns: list[int], q: float) -> int:
    return sorted(ns)[max(1, math.ceil(q / 100 * len(ns))) - 1]


@settings(max_examples=60, deadline=None)
@given(durations, st.lists(st.integers(min_value=0, max_value=3 * CHUNK), max_size=6))
def test_percentiles_are_never_low_and_at_most_one_bin_high_and_the_extremes_exact(ns, cuts):
    times = StepTimes(["a"])
    fill(times, ns, cuts)
    channel = times.channels[("a", "doStep")]
    s = channel.summary()
    assert s["count"] == len(ns)
    assert channel.min_ns == min(ns) and channel.max_ns == max(ns)
    assert s["max_at"] == pytest.approx(0.001 * ns.index(max(ns)))
    for q in (50, 99):
        exact = nearest_rank(ns, q)
        got = channel.percentile(q)
        assert exact <= got * (1 + 1e-12) or got == max(ns)
        assert got <= max(exact * STEP_RATIO * (1 + 1e-12), EDGES_NS[0], min(ns))


@settings(max_examples=40, deadline=None)
@given(durations, st.lists(st.integers(min_value=0, max_value=3 * CHUNK), max_size=6))
def test_where_the_chunks_are_cut_changes_no_figure(ns, cuts):
    whole, cut = StepTimes(["a"]), StepTimes(["a"])
    fill(whole, ns, [])
    fill(cut, ns, cuts)
    assert np.array_equal(whole.counts, cut.counts)
    assert whole.summary() == cut.summary()


def test_a_duration_falls_in_the_bin_whose_edges_hold_it():
    ns = np.array([0, 1, 10, 11, 100, 12345, 10 ** 9, 10 ** 12, 10 ** 14])
    index = bin_of(ns)
    assert np.array_equal(index, np.searchsorted(EDGES_NS, ns))
    assert index[-1] == len(EDGES_NS)  # beyond the range: the last bin


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=3 * CHUNK),
       st.lists(st.integers(min_value=0, max_value=3 * CHUNK), max_size=6))
def test_the_longest_run_of_overruns_is_counted_across_chunks(late, cuts):
    times = StepTimes(["a"], realtime=1.0)
    over = times.rows[("frame", "end_late")]
    values = [5 if x else -5 for x in late]
    k = 0
    for i, end in enumerate([*sorted(set(c for c in cuts if 0 < c < len(late))), len(late)]):
        while k < end:
            n = min(end - k, CHUNK)
            half = i % 2
            times.buffer[over, half * CHUNK:half * CHUNK + n] = values[k:k + n]
            times.fold(n, k, 0.0, 0.001, half)
            k += n
    longest = run = 0
    for x in late:
        run = run + 1 if x else 0
        longest = max(longest, run)
    assert times.longest_overruns == longest and times.overruns == sum(late) and times.frames == len(late)


def test_the_rows_a_paced_run_handed_on_are_not_salvaged_twice():
    class Rows:
        def __init__(self):
            self.times = []

        def write(self, times, values):
            self.times += list(times)

    beacon, sink = Beacon.shared(2), Rows()
    block = _Block(16, 2, [sink], beacon)
    for i in range(5):
        block.times[block.row], block.values[block.row] = float(i), (i, -i)
        block.row += 1
        block.count[5] = block.row
    block.hand(3)
    salvaged, values = beacon.pending_rows()
    assert sink.times == [0.0, 1.0, 2.0] and list(salvaged) == [3.0, 4.0] and values.tolist() == [[3, -3], [4, -4]]
    block.hand(8)
    assert sink.times == [0.0, 1.0, 2.0, 3.0, 4.0] and len(beacon.pending_rows()[0]) == 0 and block.row == 0


def test_a_piece_goes_to_one_sink_at_a_time_and_counts_as_handed_once_on_disk():
    class Rows:
        def __init__(self, durable: bool):
            self.durable, self.times = durable, []

        def write(self, times, values):
            self.times += list(times)

    disk, memory = Rows(True), Rows(False)
    beacon = Beacon.shared(1)
    block = _Block(16, 1, [disk, memory], beacon)  # the durable sink is handed rows last, whatever the order
    for i in range(3):
        block.times[block.row], block.values[block.row] = float(i), (i,)
        block.row += 1
        block.count[5] = block.row
    block.hand_next(2)
    assert memory.times == [0.0, 1.0] and disk.times == [] and len(beacon.pending_rows()[0]) == 3
    block.hand_next(2)
    assert disk.times == [0.0, 1.0] and list(beacon.pending_rows()[0]) == [2.0] and block.pending() == 1
    block.hand_next(2)  # a piece begun and a flush: the other sink gets it too, nothing twice
    block.flush()
    assert memory.times == disk.times == [0.0, 1.0, 2.0] and block.pending() == 0


def test_a_long_run_s_envelope_stays_bounded_and_exact_per_block(monkeypatch):
    monkeypatch.setattr(timing, "ENVELOPE_CAP", 16)
    times = StepTimes(["a"])
    ns = np.random.default_rng(1).integers(1, 10 ** 6, size=20_000)
    fill(times, list(ns), [700, 5000, 5001])
    t, top, mean = times.channels[("a", "doStep")].envelope()
    b = times.env_block
    assert len(t) <= 16 and b == 2048
    assert np.array_equal(top * 1e3, [ns[i:i + b].max() for i in range(0, len(ns), b)])
    assert np.allclose(mean * 1e3, [ns[i:i + b].mean() for i in range(0, len(ns), b)])
    assert np.allclose(t, 0.001 * np.arange(0, len(ns), b))


def test_a_controller_that_stalls_once_is_reported_with_that_step_and_its_time(cli_env, test_fmu, capsys):
    fmu = test_fmu("hfv_test_stall_controller")
    assert main(["run", "--controller", str(fmu), "--scenario", "small-step", "--stop-time", "1", "--out", "stall",
                 "--step-times"]) == 0
    m = json.loads((cli_env / "stall" / "metrics.json").read_text())
    s = m["step_timing"]["controller"]["doStep"]
    assert s["count"] == m["steps"] == 1000
    assert 5000 <= s["max_us"] < 50_000 and s["max_at"] == pytest.approx(0.2, abs=1e-9)
    assert s["p99_us"] < 2500 and s["min_us"] <= s["p50_us"] <= s["p99_us"] <= s["max_us"]
    assert set(m["step_timing"]) == {"reference", "controller", "plant"} and "histogram" in m["step_timing_method"]
    rows = np.genfromtxt(cli_env / "stall" / "step_times.csv", delimiter=",", names=True)
    assert len(rows) == 1000 and rows["time"][np.argmax(rows["controllerdoStep_us"])] == pytest.approx(0.2)
    assert rows["controllerdoStep_us"].max() == pytest.approx(s["max_us"], abs=1e-3)
    assert (cli_env / "stall" / "step_times.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert re.search(r"\n  controller .* ms  0\.2\n", out) and "step_times.png" in out  # its max, in ms, and when


def test_a_run_without_step_times_leaves_no_earlier_run_s_timing_files(cli_env):
    common = ["run", "--controller", "lqr", "--scenario", "small-step", "--stop-time", "0.2", "--out", "again"]
    assert main([*common, "--step-times"]) == 0
    assert (cli_env / "again" / "step_times.csv").exists() and (cli_env / "again" / "step_times.png").exists()
    assert main([*common, "--no-figures"]) == 0
    assert not (cli_env / "again" / "step_times.csv").exists() and not (cli_env / "again" / "step_times.png").exists()
