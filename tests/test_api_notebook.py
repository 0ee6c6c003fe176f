"""The API in a real Jupyter kernel (ipykernel through jupyter_client, as a notebook runs its cells)."""

from __future__ import annotations

import os
import time

import pytest

from .conftest import ROOT

jupyter_client = pytest.importorskip("jupyter_client")
pytest.importorskip("ipykernel")


class Kernel:
    """A kernel in a folder of its own, with the session's FMUs; run(code) -> (stdout, error or None)."""

    def __init__(self, cwd, build_dir) -> None:
        from jupyter_client.manager import start_new_kernel

        env = {**os.environ, "PYTHONPATH": str(ROOT), "HFV_COSIM_BUILD_DIR": str(build_dir)}
        self.km, self.kc = start_new_kernel(kernel_name="python3", cwd=str(cwd), env=env)

    def run(self, code: str, interrupt_after: float | None = None, timeout: float = 300) -> tuple[str, str | None]:
        self.kc.execute(code)
        out, error, started = [], None, time.monotonic()
        interrupted = interrupt_after is None
        while True:
            wait = 0.2 if not interrupted else timeout
            try:
                msg = self.kc.get_iopub_msg(timeout=wait)
            except Exception:  # queue.Empty: time to interrupt, or the cell hangs
                if not interrupted and time.monotonic() - started >= interrupt_after:
                    self.km.interrupt_kernel()
                    interrupted = True
                    continue
                if interrupted:
                    raise
                continue
            kind, content = msg["msg_type"], msg["content"]
            if kind == "stream" and content["name"] == "stdout":
                out.append(content["text"])
            elif kind == "error":
                error = f"{content['ename']}: {content['evalue']}"
            elif kind == "status" and content["execution_state"] == "idle" and msg["parent_header"]:
                return "".join(out), error
            if not interrupted and time.monotonic() - started >= interrupt_after:
                self.km.interrupt_kernel()
                interrupted = True

    def close(self) -> None:
        self.kc.stop_channels()
        self.km.shutdown_kernel(now=True)


@pytest.fixture
def kernel(build_dir, tmp_path):
    k = Kernel(tmp_path, build_dir)
    yield k
    k.close()


def test_in_a_kernel_simulate_runs_with_the_forked_result_and_keeps_no_thread_of_its_own(kernel):
    out, error = kernel.run(
        "import threading, cosim\n"
        "before = threading.active_count()\n"
        "sim = cosim.simulate('small-step', 'lqr', stop_time=1, record_every=1)\n"
        "again = cosim.simulate('small-step', 'lqr', stop_time=1, record_every=1)\n"
        "print(sim.status, len(sim.result), (sim.result == again.result).all(), threading.active_count() - before)\n")
    assert error is None, error
    assert out.split() == ["ok", "1001", "True", "0"]


def test_interrupting_the_kernel_raises_keyboard_interrupt_with_the_partial_simulation(kernel):
    kernel.run("import cosim; cosim.simulate('small-step', 'lqr', stop_time=0.1)")  # the server, warm
    out, error = kernel.run(
        "try:\n"
        "    cosim.simulate('nominal', 'lqr', stop_time=300)\n"
        "except KeyboardInterrupt as stop:\n"
        "    print(type(stop).__name__, stop.partial.status, stop.partial.time[-1] > 0)\n",
        interrupt_after=3.0)
    assert error is None, error
    assert out.split() == ["RunInterrupted", "interrupted", "True"]
    out, error = kernel.run("print(cosim.simulate('small-step', 'lqr', stop_time=0.5).status)")
    assert (out.strip(), error) == ("ok", None)  # the kernel, and the server, go on
