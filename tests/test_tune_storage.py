"""robosync tune's storages: two processes sharing one study through Optuna's journal file and through
a real PostgreSQL server (started here, in a throwaway cluster), and SQLite kept to one process."""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import uuid
import warnings
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")

from baselines import tune  # noqa: E402
from baselines.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--scenarios", "nominal", "--seeds", "10000", "--transients", "2", "--duration", "1.5", "--tail", "2",
        "--confirm", "0"]  # fmt: skip
TRIALS = 40
"""trials the two processes run together, after the one the test's own run set the study up with"""


def _trials(storage: str, study: str = "tune") -> list:
    return optuna.load_study(study_name=study, storage=tune.open_storage(storage)).get_trials(deepcopy=False)


def _two_processes_share(storage: str, out: Path) -> None:
    """Set a study up in this process (one trial), then run two ``robosync tune`` processes on it together
    to ``TRIALS`` more: every trial complete, numbered without a gap, counted once, and both processes ran
    trials. Both join an existing study, so they start alike: neither waits for the other to create it."""
    assert main(["tune", *TINY, "--out", str(out), "--storage", storage, "--trials", "1"]) == 0
    cmd = [sys.executable, "-m", "baselines.cli", "tune", *TINY, "--out", str(out), "--storage", storage,
           "--trials", str(TRIALS + 1)]  # fmt: skip
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]  # fmt: skip
    try:
        outs = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], [o[1][-600:] for o in outs]
    ran = [int(o[0].split("ran ")[1].split(" ")[0]) for o in outs]
    trials = _trials(storage)
    assert [t.state.name for t in trials] == ["COMPLETE"] * len(trials)
    assert [t.number for t in trials] == list(range(len(trials)))
    # at most one extra per process past the total: both may see TRIALS started and start one more each
    assert 1 + sum(ran) == len(trials) and TRIALS + 1 <= len(trials) <= TRIALS + 2, (ran, len(trials))
    assert min(ran) >= 1, ran  # both worked on the study
    assert len({t.user_attrs["worker"] for t in trials[1:]}) == 2


@pytest.mark.slow
def test_two_processes_share_one_journal_file_without_losing_trials(tmp_path):
    _two_processes_share(f"journal:{tmp_path / 'shared.journal'}", tmp_path)


# --- a real PostgreSQL server ------------------------------------------------------------------
def _postgres_bin() -> Path | None:
    """The folder of PostgreSQL's server programs (``initdb``, ``pg_ctl``): ``pg_config --bindir``, else
    Debian's ``/usr/lib/postgresql/N/bin`` (the newest), else ``initdb`` on PATH; None without one."""
    found = []
    with contextlib.suppress(OSError, subprocess.CalledProcessError):
        found.append(subprocess.run(["pg_config", "--bindir"], capture_output=True, text=True, check=True).stdout.strip())
    found += sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name), reverse=True)
    found += [str(Path(p).resolve().parent) for p in [shutil.which("initdb")] if p]
    return next((Path(d) for d in found if (Path(d) / "initdb").exists() and (Path(d) / "pg_ctl").exists()), None)


def _server_user() -> str | None:
    """Who runs the server: this user, or where that is root (which PostgreSQL refuses) the ``postgres``
    user that Debian's package creates; None where there is none."""
    if os.geteuid() != 0:
        return pwd.getpwuid(os.geteuid()).pw_name
    with contextlib.suppress(KeyError):
        return pwd.getpwnam("postgres").pw_name
    return None


@pytest.fixture(scope="module")
def postgres_server():
    """A throwaway PostgreSQL cluster in a temporary folder, reached through a Unix socket there only (no
    TCP port to collide on), with trust authentication for the user ``robosync``; yields the socket folder
    and stops the server and removes the folder afterwards."""
    pytest.importorskip("psycopg2", reason="the PostgreSQL driver psycopg2 (pip install psycopg2-binary) is missing")
    bindir, user = _postgres_bin(), _server_user()
    if bindir is None:
        pytest.skip("no PostgreSQL server programs (initdb, pg_ctl): on Debian, apt-get install postgresql")
    if user is None:
        pytest.skip("running as root and there is no 'postgres' user to run the PostgreSQL server as")
    run_as = {} if os.geteuid() != 0 else {"user": user}
    folder = Path(tempfile.mkdtemp(prefix="robosync-pg-", dir="/tmp"))  # short: a socket path has 107 bytes at most
    shutil.chown(folder, user)
    data, log = folder / "data", folder / "server.log"
    initdb = [str(bindir / "initdb"), "-D", str(data), "-U", "robosync", "--auth=trust", "-E", "UTF8", "--no-sync"]
    options = f"-k {folder} -c listen_addresses='' -c fsync=off"
    start = [str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "-o", options, "start"]
    try:
        subprocess.run(initdb, capture_output=True, text=True, check=True, **run_as)
        subprocess.run(start, capture_output=True, text=True, check=True, **run_as)
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        raise AssertionError(f"{exc.cmd[0]} failed: {exc.stderr}{log.read_text() if log.exists() else ''}") from exc
    try:
        yield folder
    finally:
        subprocess.run([str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"], capture_output=True,
                       **run_as)  # fmt: skip
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def postgres_url(postgres_server):
    """A new, empty database on the test's server, as the SQLAlchemy URL ``robosync tune --storage`` takes."""
    import psycopg2

    name = f"tune_{uuid.uuid4().hex[:12]}"
    with contextlib.closing(psycopg2.connect(dbname="postgres", user="robosync", host=str(postgres_server))) as db:
        db.autocommit = True
        db.cursor().execute(f"CREATE DATABASE {name}")
    return f"postgresql+psycopg2://robosync@/{name}?host={postgres_server}"


@pytest.mark.slow
def test_two_processes_share_one_postgresql_study_without_losing_trials(tmp_path, postgres_url):
    _two_processes_share(postgres_url, tmp_path)


# --- SQLite: one process -----------------------------------------------------------------------
def test_sqlite_holds_one_process_and_refuses_a_second(tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'one.db'}"
    assert main(["tune", *TINY, "--out", str(tmp_path), "--storage", storage, "--trials", "2"]) == 0
    assert [t.state.name for t in _trials(storage)][:2] == ["COMPLETE"] * 2  # one process: SQLite works
    capsys.readouterr()
    assert main(["tune", *TINY, "--out", str(tmp_path), "--storage", storage, "--trials", "3", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "a SQLite file holds one process's trials" in err and "journal file" in err and "PostgreSQL" in err
    study = optuna.load_study(study_name="tune", storage=tune.open_storage(storage))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Optuna: a heartbeat storage "is supposed to be used with Study.optimize"
        study.ask().set_user_attr("worker", f"{socket.gethostname()}:1")  # a trial running in another live process
    assert main(["tune", *TINY, "--out", str(tmp_path), "--storage", storage, "--trials", "3"]) == 2
    err = capsys.readouterr().err
    assert f"has trials running in {socket.gethostname()}:1" in err and "journal file" in err, err


def test_a_postgresql_url_without_a_driver_says_how_to_name_one():
    missing = ImportError("Failed to import DB access module for the specified storage URL.")
    hint = tune.study.driver_hint("postgresql://robosync@db-host/robosync", missing)
    assert "pip install psycopg2-binary and write postgresql+psycopg2://" in hint and "psycopg[binary]" in hint
    assert tune.study.driver_hint("postgresql+psycopg2://robosync@db-host/robosync", missing) == ""  # it names one
    assert tune.study.driver_hint("postgresql://robosync@db-host/robosync", ConnectionError("refused")) == ""
