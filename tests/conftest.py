import os

# pymavlink speaks MAVLink 1 unless told otherwise before import; PX4 speaks 2.
os.environ.setdefault("MAVLINK20", "1")

# The tests are an entry point: the numba cache folder and LLVM's options, as the CLI sets them.
from clover_stsmc import _jit  # noqa: E402

_jit.configure()


def _is_worker(config) -> bool:
    return hasattr(config, "workerinput")  # a pytest-xdist worker; the controller has none


def pytest_configure(config):
    # Before the workers start (they inherit the environment): one file for the fault matrix's rows.
    if not _is_worker(config) and config.pluginmanager.hasplugin("xdist") and getattr(config.option, "numprocesses", None):
        import tempfile

        from tests.fault_matrix import ROWS_FILE_ENV

        fd, path = tempfile.mkstemp(prefix="fault-matrix-", suffix=".jsonl")
        os.close(fd)
        os.environ[ROWS_FILE_ENV] = path
        config._fault_rows_file = path


def pytest_unconfigure(config):
    path = getattr(config, "_fault_rows_file", None)
    if path and os.path.exists(path):
        os.unlink(path)


def pytest_sessionstart(session):
    # Tests that start a simulator or a node as a process wait for it a fixed time (a heartbeat in
    # 30 s, a dry run in real time): they load the kernels from the cache, compiled here first,
    # where no wait is timed. On an empty cache that is the one cold compile (10-60 s here). Under
    # pytest-xdist the controller compiles before it starts the workers, which then load them.
    if _is_worker(session.config):
        return
    from clover_stsmc.warmup import warm_kernels
    from clover_stsmc.config import Config

    warm_kernels(Config(), ["stsmc", "pid"], sitl=True)


def pytest_terminal_summary(terminalreporter):
    # The fault matrix: every row is a test; the table is what they observed.
    from tests.fault_matrix import recorded, table

    rows = recorded()
    if rows:
        terminalreporter.write_sep("=", "fault matrix")
        terminalreporter.write_line(table(rows))
