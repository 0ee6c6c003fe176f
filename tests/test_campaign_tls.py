"""Campaigns over TLS: a scheduler and a worker on loopback that only talk to holders of the cluster's certificate."""

from __future__ import annotations

import csv
import socket
import subprocess
import sys
import time

import pytest
from distributed import Client
from distributed.security import Security  # its temporary() certificates need the cryptography package

from cosim.cli import main
from cosim.config.scenario import PROJECT_SCENARIOS
from cosim.engine.master import ConfigError
from cosim.jobs.campaign import run_campaign, tls_security

UNCERTAINTY = str(PROJECT_SCENARIOS / "uncertainty-default.toml")


def pem_files(directory, name: str) -> tuple[str, str, str]:
    """A fresh throw-away CA with its certificate and key, as PEM files: (ca, cert, key)."""
    sec = Security.temporary()  # in current distributed the fields hold the PEM text itself
    directory.mkdir(exist_ok=True)
    paths = []
    for suffix, text in (("ca.pem", sec.tls_ca_file), ("cert.pem", sec.tls_client_cert),
                         ("key.pem", sec.tls_client_key)):
        path = directory / f"{name}-{suffix}"
        path.write_text(text)
        paths.append(str(path))
    return tuple(paths)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """A TLS Dask scheduler and one worker as separate processes on loopback; (address, ca, cert, key)."""
    d = tmp_path_factory.mktemp("tls")
    ca, cert, key = pem_files(d / "pki", "cluster")
    port = _free_port()
    address = f"tls://127.0.0.1:{port}"
    tls = ["--tls-ca-file", ca, "--tls-cert", cert, "--tls-key", key]
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=d)
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard", "--protocol", "tls", *tls], **quiet)]
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads",
                                       "1", "--no-nanny", "--no-dashboard", "--local-directory", str(d / "w"),
                                       *tls], **quiet))
        with Client(address, timeout="30s", security=tls_security(ca, cert, key)) as c:
            c.wait_for_workers(1, timeout=30)
        yield address, ca, cert, key
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_a_campaign_runs_on_a_tls_cluster(build_dir, tls_cluster, tmp_path):
    address, ca, cert, key = tls_cluster
    summary = run_campaign("nominal", "lqr", 2, UNCERTAINTY, tmp_path / "c", scheduler=address, stop_time=1.0,
                           build_dir=str(build_dir), security=tls_security(ca, cert, key))
    rows = list(csv.DictReader((tmp_path / "c" / "runs.csv").open()))
    assert [r["status"] for r in rows] == ["ok", "ok"] and summary["runs"] == 2


def test_clients_without_the_cluster_certificate_are_refused(build_dir, tls_cluster, tmp_path):
    address, *_ = tls_cluster
    out = tmp_path / "none"
    with pytest.raises(ConfigError, match=r"tls:// scheduler needs a CA file, a certificate and a key"):
        run_campaign("nominal", "lqr", 2, UNCERTAINTY, out, scheduler=address, stop_time=1.0,
                     build_dir=str(build_dir))
    assert not out.exists()  # refused before anything ran or was written

    with pytest.raises(Exception):
        Client(address, timeout="5s")  # no TLS settings at all

    t0 = time.perf_counter()
    other = tls_security(*pem_files(tmp_path / "pki", "other"))  # a certificate from another CA
    with pytest.raises(ConfigError, match=rf"^cannot connect to the Dask scheduler at {address}: ") as err:
        run_campaign("nominal", "lqr", 2, UNCERTAINTY, tmp_path / "other", scheduler=address, stop_time=1.0,
                     build_dir=str(build_dir), security=other)
    assert "\n" not in str(err.value)
    assert time.perf_counter() - t0 < 40


def test_missing_tls_files_are_named(tmp_path):
    ca, cert, key = pem_files(tmp_path, "x")
    with pytest.raises(ConfigError, match="TLS key not found: .*nokey.pem"):
        tls_security(ca, cert, str(tmp_path / "nokey.pem"))
    assert tls_security(ca, cert, key).require_encryption


def test_a_local_campaign_over_tls(build_dir, tmp_path):
    summary = run_campaign("nominal", "lqr", 1, UNCERTAINTY, tmp_path / "l", workers=1, stop_time=1.0,
                           build_dir=str(build_dir), security=tls_security(*pem_files(tmp_path / "pki", "local")))
    assert summary["statuses"] == {"ok": 1}


def test_the_command_line_runs_a_campaign_over_tls_and_refuses_a_client_without_certificates(
        build_dir, tls_cluster, tmp_path, capsys):
    address, ca, cert, key = tls_cluster
    args = ["campaign", "--controller", "lqr", "--samples", "1", "--stop-time", "1", "--scheduler", address,
            "--build-dir", str(build_dir)]
    assert main([*args, "--out", str(tmp_path / "ok"), "--tls-ca-file", ca, "--tls-cert", cert,
                 "--tls-key", key]) == 0
    assert main([*args, "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hfv-cosim: error: --scheduler {address}: a tls:// scheduler needs --tls-ca-file, --tls-cert "
                   "and --tls-key"]
    assert main([*args, "--out", str(tmp_path / "half"), "--tls-ca-file", ca]) == 2
