"""The local backend of the generation runner: each shard in a fresh worker process.

Processes come from a ``forkserver`` with the worker code and the scene module preloaded, so a
process costs a fork, not an import; at most ``workers`` run at a time. Restarting per shard bounds
the memory of long runs (PyBullet clients, renderer buffers, allocator fragmentation) whatever the
number of scenes. A worker checks, before each write, that the run it belongs to is still alive, and
Linux kills it when the fork server dies, so a killed run leaves no writers behind.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import signal
import sys
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from parceldata.synth.shard import RunSpec, SceneSummary, SceneTask, run_shard

from parceldata.errors import ParcelDataError

# Imported once by the fork server (besides the scene function's module): the worker code.
WORKER_MODULES: tuple[str, ...] = ("parceldata.synth.local_pool", "parceldata.synth.shard")


def die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent (the fork server) dies: a backstop for the
    ``alive`` pipe check below, so a killed run leaves no writers behind. (Also the report's pool
    workers' initializer, ``parceldata.eval.report_jobs``.)"""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _local_worker(out: str, cfg_blob: bytes, tasks: Sequence[SceneTask], scene_fn: str, conn: Any,
                  alive: Any) -> None:
    """Body of one local worker process: one shard, one message per scene on ``conn``, then exit.

    ``alive`` is the read end of a pipe whose only write end the main process holds: it reads as
    end-of-file the moment the main process dies (``kill -9`` included, zombie or not), and the worker
    checks it before each write, so it never writes into a folder that a restarted run may be cleaning.
    """
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and terminates us

    def guard() -> None:
        if alive.poll(0):  # EOF: the run we belong to is gone
            os._exit(1)

    try:
        guard()
        run_shard(out, pickle.loads(cfg_blob), tasks, scene_fn, on_scene=lambda s: conn.send(("scene", s)),
                  guard=guard)
    except BaseException as e:  # report everything; the parent decides
        tb = traceback.format_exc()
        try:
            blob = pickle.dumps(e)
            pickle.loads(blob)
        except Exception:
            blob = b""
        try:
            conn.send(("error", blob, tb))
        finally:
            os._exit(1)
    conn.close()


def _mp_context(scene_fn: str) -> mp.context.BaseContext:
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        # Preloading imports numpy, OpenCV, PyBullet and the scene code once, in the fork server. (On
        # Python 3.11 the server ignores the parent's sys.path, so a scene module that is importable only
        # through it, such as a test's, is imported again by each worker: slower, not wrong.)
        ctx.set_forkserver_preload([*WORKER_MODULES, scene_fn.partition(":")[0]])
        return ctx
    return mp.get_context("spawn")


def run_local(out: Path, spec: RunSpec, shards: Iterator[list[SceneTask]], *, workers: int, scene_fn: str
              ) -> Iterator[SceneSummary]:
    """Run shards in fresh worker processes, at most ``workers`` at once; yield scenes as they finish.

    Each worker reports on its own pipe; the parent sleeps in ``multiprocessing.connection.wait`` on
    the pipes and the processes' sentinels, so a finished shard is replaced at once.
    """
    ctx = _mp_context(scene_fn)
    alive_r, alive_w = ctx.Pipe(duplex=False)  # only this process holds alive_w
    cfg_blob = pickle.dumps(spec.cfg)
    running: dict[int, _Shard] = {}
    shards = iter(shards)
    exhausted = False
    next_no = 0
    try:
        while True:
            while not exhausted and len(running) < workers:
                try:
                    tasks = next(shards)
                except StopIteration:
                    exhausted = True
                    break
                r, w = ctx.Pipe(duplex=False)
                p = ctx.Process(target=_local_worker, name=f"parceldata-shard-{next_no}",
                                args=(str(out), cfg_blob, tasks, scene_fn, w, alive_r), daemon=True)
                p.start()
                w.close()  # the worker holds the write end now
                running[next_no] = _Shard(p, r, len(tasks))
                next_no += 1
            if not running:
                return
            by_handle = {}
            for no, sh in running.items():
                by_handle[sh.conn] = no
                by_handle[sh.process.sentinel] = no
            for ready in mp_connection.wait(list(by_handle)):
                no = by_handle[ready]
                if no not in running:
                    continue
                sh = running[no]
                yield from sh.drain(no)
                if ready is sh.process.sentinel or sh.eof:
                    sh.process.join()
                    yield from sh.drain(no)
                    sh.finish(no)
                    del running[no]
    finally:
        for sh in running.values():
            if sh.process.is_alive():
                sh.process.terminate()
        for sh in running.values():
            sh.process.join(timeout=10)
            sh.conn.close()
        alive_r.close()
        alive_w.close()


class _Shard:
    """A running worker process, its result pipe and the scenes still to come from it."""

    def __init__(self, process: Any, conn: Any, n: int) -> None:
        self.process, self.conn, self.remaining, self.eof = process, conn, n, False

    def drain(self, no: int) -> Iterator[SceneSummary]:
        while not self.eof and self.conn.poll(0):
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                self.eof = True
                break
            if msg[0] == "scene":
                self.remaining -= 1
                yield msg[1]
            else:
                _raise_worker_error(no, msg[1], msg[2])

    def finish(self, no: int) -> None:
        code = self.process.exitcode
        self.conn.close()
        if self.remaining and code:
            raise RuntimeError(f"worker of shard {no} died with exit code {code} before it finished its scenes "
                               f"(out of memory or a simulator crash?); run the same command again to resume")
        if self.remaining:
            raise RuntimeError(f"worker of shard {no} exited without finishing its scenes")


def _raise_worker_error(shard_no: int, blob: bytes, tb: str) -> None:
    exc = None
    if blob:
        try:
            exc = pickle.loads(blob)
        except Exception:
            exc = None
    if isinstance(exc, ParcelDataError):
        raise exc
    if isinstance(exc, KeyboardInterrupt):
        raise exc
    raise RuntimeError(f"a worker failed in shard {shard_no}:\n{tb}")
