"""A local worker process: `python -m geoweather.distribute.worker FD THREADS`.

Started by `processes.ProcessPool` as a fresh interpreter (never a fork of the driver, whose
numba, torch and TBB threads may already run), with its thread budget in its environment and
one end of a socket pair as file descriptor FD, over which it talks with the driver
(`multiprocessing.connection` framing, pickled messages):

    driver -> worker   ("job", job_bytes)   ("frame", i)   ("stop",)
    worker -> driver   ("ready", {...})     ("setup", WorkerSetup)   ("done", FrameResult)
                       ("error", kind, message, traceback)

The driver's death closes the socket: the worker's next receive ends it (no orphan keeps
writing into a run folder another process may claim).
"""
from __future__ import annotations

import os
import signal
import sys
import time
import traceback


def main(argv: list[str] | None = None) -> int:
    t_main = time.time()
    argv = sys.argv[1:] if argv is None else argv
    fd, threads = int(argv[0]), int(argv[1])
    from multiprocessing.connection import Connection

    conn = Connection(fd)
    # Ctrl-C in a terminal reaches the whole process group: the driver handles it (it stops
    # sending frames and closes the socket), so a worker finishes the frame it is writing.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from ..jit import limit_threads
        from .job import FrameRenderer

        limit_threads(threads)
        started = float(os.environ.get("GEOWEATHER_WORKER_STARTED", "nan"))
        conn.send(("ready", {"pid": os.getpid(), "threads": threads, "exec_to_main_s": t_main - started,
                             "import_s": time.time() - t_main}))
        renderer, job = None, 0
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the driver is gone
                return 0
            if msg[0] == "job":
                job, renderer = msg[1], None  # the last job's state goes before the next is built
                renderer = FrameRenderer(msg[2])
                conn.send(("setup", job, renderer.setup))
            elif msg[0] == "frame":
                conn.send(("done", job, renderer.render(int(msg[1]))))
            elif msg[0] == "stop":
                return 0
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return 0
    except BaseException as e:  # noqa: BLE001 - every failure goes to the driver, which words it
        try:
            conn.send(("error", type(e).__name__, str(e), traceback.format_exc()[-4000:],
                       getattr(e, "errno", None), getattr(e, "filename", None)))
        except (OSError, EOFError):
            pass
        return 1


if __name__ == "__main__":
    sys.exit(main())
