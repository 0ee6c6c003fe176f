"""The plant's loop-break perturbations: a gain on the command's deviation from trim and a transport
delay, per channel, before saturation and the actuator lag (the instruments of the margins job)."""

from __future__ import annotations

import math

import pytest
from fmpy.fmi1 import FMICallException

from plant_fmu.variables import DELAY_RECORDS, STATES

H = 1e-3


def commands(n: int, start: float, seed: int = 1) -> list[float]:
    """A command that changes at every frame (a small deterministic walk around start)."""
    return [start + 1e-3 * math.sin(0.37 * k + seed) for k in range(n)]


def applied_series(inst, channel: str, inputs: list[float], step: float = H) -> list[float]:
    """The applied command after every step when the inputs are set one per step."""
    out = []
    for k, u in enumerate(inputs):
        inst.set(**{channel: u})
        inst.do_step(k * step, step)
        out.append(inst.get(f"{channel}_applied")[0])
    return out


@pytest.mark.parametrize("channel", ["Phi", "delta_e"])
def test_without_gain_or_delay_the_command_passes_through_untouched(make_instance, channel):
    inst = make_instance("cs")
    u0 = inst.get(channel)[0]
    inputs = commands(200, u0)
    assert applied_series(inst, channel, inputs) == inputs  # the same bits: nothing computed on the way


@pytest.mark.parametrize("channel", ["Phi", "delta_e"])
def test_the_gain_scales_the_deviation_from_trim(make_instance, channel):
    inst = make_instance("cs", **{f"k_{channel}": 2.5})
    trim = inst.get(f"{channel}_trim")[0]
    assert trim == inst.get(channel)[0] != 0.0  # the builder baked the trim in
    inputs = commands(50, trim)
    assert applied_series(inst, channel, inputs) == [trim + 2.5 * (u - trim) for u in inputs]


@pytest.mark.parametrize("frames", [1, 3, 40])
@pytest.mark.parametrize("channel", ["Phi", "delta_e"])
def test_a_delay_of_whole_frames_shifts_the_applied_command_by_as_many_frames(make_instance, channel, frames):
    inst = make_instance("cs", **{f"delay_{channel}": frames * H})
    inputs = commands(300, inst.get(channel)[0])
    applied = applied_series(inst, channel, inputs)
    # After step k (at t_k+1) the command in force is the one set at t_(k+1-frames); before the first
    # record the first command.
    expected = [inputs[max(0, k + 1 - frames)] for k in range(len(inputs))]
    assert applied == expected


def test_a_fractional_delay_switches_inside_a_frame_at_the_delayed_time(make_instance):
    """Commands held for 1 ms, read every 0.1 ms, delayed 0.35 ms: the switch falls between the reads
    0.3 and 0.4 ms after each change."""
    inst = make_instance("cs", delay_delta_e=0.35e-3)
    base = inst.get("delta_e")[0]
    step, held = 1e-4, 10
    values = commands(30, base)
    seen = []
    for k in range(len(values) * held):
        if k % held == 0:
            inst.set(delta_e=values[k // held])
        inst.do_step(k * step, step)
        seen.append(inst.get("delta_e_applied")[0])
    for j in range(1, len(values)):
        after = [seen[j * held + i] for i in range(held)]  # reads at t_j + 0.1 ms ... t_j + 1.0 ms
        assert after[:3] == [values[j - 1]] * 3 and after[3:] == [values[j]] * 7, j


def test_a_fractional_delay_keeps_the_solver_accurate(make_instance):
    """The internal steps land on the switch times: a 1 ms frame with a 0.35 ms delay gives the states of a
    run at 0.05 ms steps whose delay is a whole number of them, to RK4 accuracy (not to a frame's)."""
    coarse = make_instance("cs", name="coarse", delay_delta_e=0.35e-3, Q_init=0.002)
    fine = make_instance("cs", name="fine", delay_delta_e=0.35e-3, Q_init=0.002, solver_step=0.05e-3)
    values = commands(400, coarse.get("delta_e")[0])
    worst = 0.0
    for k, u in enumerate(values):
        coarse.set(delta_e=u)
        coarse.do_step(k * H, H)
        fine.set(delta_e=u)
        for i in range(20):
            fine.do_step(k * H + i * 0.05e-3, 0.05e-3)
        a, b = coarse.get(*STATES[:5]), fine.get(*STATES[:5])
        worst = max(worst, max(abs(x - y) / max(1.0, abs(y)) for x, y in zip(a, b)))
    assert worst < 1e-9


def test_the_delayed_command_history_is_part_of_the_saved_state(make_instance):
    inst = make_instance("cs", delay_Phi=7.5e-3)
    inputs = commands(120, inst.get("Phi")[0])
    applied_series(inst, "Phi", inputs[:60])
    state = inst.save()
    first = [applied_series_at(inst, "Phi", u, 60 + k) for k, u in enumerate(inputs[60:])]
    inst.restore(state)
    again = [applied_series_at(inst, "Phi", u, 60 + k) for k, u in enumerate(inputs[60:])]
    assert first == again
    inst.free_state(state)


def applied_series_at(inst, channel: str, u: float, k: int) -> list[float]:
    inst.set(**{channel: u})
    inst.do_step(k * H, H)
    return inst.get(f"{channel}_applied", *STATES)


@pytest.mark.parametrize("channel, change", [("Phi", 1e-4), ("delta_e", 1e-5)])
def test_a_delay_that_needs_more_history_than_kept_is_a_discard_that_says_so(make_instance, channel, change):
    inst = make_instance("cs", **{f"delay_{channel}": (DELAY_RECORDS + 10) * H})
    u0 = inst.get(channel)[0]
    with pytest.raises(FMICallException):
        for k in range(DELAY_RECORDS + 5):
            inst.set(**{channel: u0 + (change if k % 2 else 0.0)})
            inst.do_step(k * H, H)
    assert "transport delay needs more than" in inst.log.last(2)


def test_a_serialized_state_with_a_corrupt_command_history_is_refused(make_instance):
    """The history's count indexes the model's memory: a state from a file with a count out of range is
    no state of this FMU (else it would read past the memory)."""
    import struct

    inst = make_instance("cs", delay_Phi=3 * H)
    applied_series(inst, "Phi", commands(10, inst.get("Phi")[0]))
    blob = bytearray(inst.serialize(inst.save()))
    n_reals = len(inst.vr) - (inst.version == 3)  # the table's variables (FMI 3 also lists time)
    count = 40 + 8 * n_reals  # header and Dynamic's fields, r[] of the variables, then the first channel's count
    assert 1 <= struct.unpack_from("<d", blob, count)[0] <= DELAY_RECORDS
    for bad in (-1.0, 1e6, 2.5):
        corrupt = bytearray(blob)
        struct.pack_into("<d", corrupt, count, bad)
        with pytest.raises(FMICallException):
            inst.deserialize(bytes(corrupt))


def test_a_negative_delay_is_refused_at_initialization(make_instance):
    with pytest.raises(FMICallException):
        make_instance("cs", delay_delta_e=-1e-3)


def test_a_long_step_with_two_delay_events_near_its_end_ends(plant_fmu, tmp_path):
    """A step longer than the time reached, cut by two delay events of which one lies a few ulps before the
    step's end: the segment left after it has nothing to integrate, and the step ends (it once looped
    forever). In a child process, with a time limit, since a hang is the failure."""
    import subprocess
    import sys

    script = tmp_path / "long_step.py"
    script.write_text(f"""
from fmpy import simulate_fmu, extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description({str(plant_fmu)!r})
vr = {{v.name: v.valueReference for v in md.modelVariables}}
s = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(plant_fmu)!r}), modelIdentifier="HfvPlant", instanceName="p")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.setReal([vr["delay_Phi"], vr["delay_delta_e"]], [0.09999999999999999, 0.007])
s.enterInitializationMode()
s.exitInitializationMode()
phi, de = s.getReal([vr["Phi"], vr["delta_e"]])
s.setReal([vr["Phi"], vr["delta_e"]], [phi + 1e-4, de + 1e-5])
s.doStep(0.0, 0.001)
s.setReal([vr["Phi"], vr["delta_e"]], [phi + 2e-4, de + 2e-5])
s.doStep(0.001, 0.1)
print("ended", s.getReal([vr["time"] if "time" in vr else vr["V"]])[0])
""")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("ended"), proc.stderr
