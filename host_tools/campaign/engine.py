"""Running a campaign: chunks of work, a cache of finished chunks, and the executors.

A campaign is a list of chunks; a chunk is a module-level function and its keyword arguments
(plain JSON values), so any worker (a local process, a Dask worker on another machine) can import
and run it. A chunk returns a list of records (flat dicts). Each finished chunk is written to the
cache folder at once, under its key, with its arguments, the code version that computed it and a
checksum of its records: a rerun skips every chunk whose cached arguments and code version match
and whose records still have their checksum, so an interrupted campaign resumes where it stopped,
a changed setting recomputes only what it changes, and a file edited by hand or written by other
code is recomputed (and said so on stderr). Results come back in chunk order whatever the executor, so the
outputs of a serial, a process-pool and a Dask run are the same.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from ..progress import progress_line

CACHE_FORMAT = 2


def code_version() -> str:
    """What a cached chunk's records depend on: the kernels' digest (the numba cache's key) and
    every source of host_tools (emulator, cases, definitions)."""
    import firmware_ref

    host = Path(__file__).resolve().parents[1]
    return firmware_ref.source_digest(sorted(host.rglob("*.py")), firmware_ref.kernel_digest().encode())


def records_checksum(records: list[dict]) -> str:
    """SHA-256 of the records' canonical JSON (keys sorted; NaN and inf as JSON spells them)."""
    return hashlib.sha256(json.dumps(records, sort_keys=True, allow_nan=True).encode()).hexdigest()


class CampaignError(RuntimeError):
    """A campaign that cannot run as asked (the message says why)."""


@dataclass(frozen=True)
class Chunk:
    key: str                     # unique in the campaign, safe as a file name
    func: str                    # "package.module:function"
    kwargs: dict = field(default_factory=dict)

    def run(self) -> list[dict]:
        return call_chunk(self.func, self.kwargs)


def call_chunk(func: str, kwargs: dict) -> list[dict]:
    """Import and call a chunk function (module level, so workers in other processes find it)."""
    module, name = func.split(":")
    return getattr(importlib.import_module(module), name)(**kwargs)


class ChunkCache:
    """One JSON file per finished chunk: {"format", "code_version", "func", "kwargs", "checksum",
    "records"}. ``stale`` lists the chunks found but not trusted, with the reason."""

    def __init__(self, folder: str | Path | None, log=None):
        self.folder = Path(folder) if folder is not None else None
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.version = code_version()
        self.stale: list[tuple[str, str]] = []
        self.log = log if log is not None else (lambda text: print(text, file=sys.stderr))

    def _path(self, chunk: Chunk) -> Path:
        return self.folder / f"{chunk.key}.json"

    def get(self, chunk: Chunk) -> list[dict] | None:
        if self.folder is None:
            return None
        path = self._path(chunk)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return self._distrust(chunk, "not readable JSON (a torn or foreign file)")
        if not isinstance(data, dict):
            return self._distrust(chunk, "not a cache record")
        if data.get("format") != CACHE_FORMAT:
            return self._distrust(chunk, f"cache format {data.get('format')!r}, not {CACHE_FORMAT}")
        if data.get("func") != chunk.func or data.get("kwargs") != json.loads(json.dumps(chunk.kwargs)):
            return None            # another setting: an ordinary miss
        if data.get("code_version") != self.version:
            return self._distrust(chunk, f"computed by other code (version {data.get('code_version')}, "
                                         f"this is {self.version})")
        records = data.get("records")
        if not isinstance(records, list) or data.get("checksum") != records_checksum(records):
            return self._distrust(chunk, "its records do not match their checksum (edited or damaged)")
        return records

    def _distrust(self, chunk: Chunk, why: str) -> None:
        self.stale.append((chunk.key, why))
        self.log(f"campaign cache: {self._path(chunk)}: {why}; recomputing")
        return None

    def put(self, chunk: Chunk, records: list[dict]) -> None:
        if self.folder is None:
            return
        path = self._path(chunk)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"format": CACHE_FORMAT, "code_version": self.version, "func": chunk.func,
                                   "kwargs": chunk.kwargs, "checksum": records_checksum(records),
                                   "records": records}, allow_nan=True))
        os.replace(tmp, path)      # atomic: a killed run leaves whole files or none


class Progress:
    """One line on stderr, rewritten: done/total, cached, elapsed, estimated time left."""

    def __init__(self, name: str, total: int, cached: int, stream=sys.stderr, enabled: bool = True):
        self.name, self.total, self.cached, self.stream = name, total, cached, stream
        self.enabled = enabled and total > 0
        self.done = cached
        self.t0 = time.monotonic()

    def step(self) -> None:
        self.done += 1
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        computed = self.done - self.cached
        todo = self.total - self.done
        eta = f", ~{elapsed / computed * todo:.0f} s left" if computed and todo else ""
        width = 30
        bar = "#" * int(width * self.done / self.total)
        progress_line(f"{self.name}: [{bar:<{width}s}] {self.done}/{self.total} chunks "
                      f"({self.cached} cached), {elapsed:.0f} s{eta}   ", self.stream, final=self.done == self.total)


def _serial(todo: list[Chunk]) -> Iterable[tuple[Chunk, list[dict]]]:
    for chunk in todo:
        yield chunk, chunk.run()


def _process_pool(todo: list[Chunk], workers: int) -> Iterable[tuple[Chunk, list[dict]]]:
    import multiprocessing

    # spawn: a clean interpreter per worker (numba and threads do not survive fork well)
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(call_chunk, c.func, c.kwargs): c for c in todo}
        try:
            for f in as_completed(futures):
                yield futures[f], f.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise


def _dask(todo: list[Chunk], address: str) -> Iterable[tuple[Chunk, list[dict]]]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise CampaignError("the Dask executor needs dask's distributed package: "
                            "pip install 'pulsar-ssp-ref[dask]'") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise CampaignError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        futures = {client.submit(call_chunk, c.func, c.kwargs, key=f"ssp-{c.key}-{id(c)}", pure=False): c
                   for c in todo}
        for f in dask_completed(list(futures)):
            yield futures[f], f.result()
    finally:
        client.close()


def executor_kind(executor: str) -> str:
    if executor in ("process", "serial"):
        return executor
    if executor.startswith(("tcp://", "tls://", "ws://", "inproc://")):
        return "dask"
    raise CampaignError(f"unknown executor {executor!r}: use process, serial or a Dask scheduler address "
                        "(tcp://127.0.0.1:8786)")


def run_chunks(name: str, chunks: list[Chunk], cache_dir: str | Path | None, executor: str = "process",
               workers: int = 2, progress: bool = True,
               on_chunk: Callable[[Chunk, list[dict]], None] | None = None) -> tuple[list[dict], dict]:
    """All records in chunk order, and run statistics {chunks, cached, computed, seconds}."""
    kind = executor_kind(executor)
    keys = [c.key for c in chunks]
    if len(set(keys)) != len(keys):
        raise CampaignError(f"{name}: chunk keys are not unique")
    cache = ChunkCache(cache_dir)
    results: dict[str, list[dict]] = {}
    for c in chunks:
        got = cache.get(c)
        if got is not None:
            results[c.key] = got
    todo = [c for c in chunks if c.key not in results]
    bar = Progress(name, len(chunks), len(results), enabled=progress)
    t0 = time.monotonic()
    if todo:
        if kind == "serial" or (kind == "process" and (workers <= 1 or len(todo) == 1)):
            stream = _serial(todo)
        elif kind == "process":
            stream = _process_pool(todo, workers)
        else:
            stream = _dask(todo, executor)
        for chunk, records in stream:
            cache.put(chunk, records)
            results[chunk.key] = records
            if on_chunk:
                on_chunk(chunk, records)
            bar.step()
    records = [r for c in chunks for r in results[c.key]]
    return records, {"chunks": len(chunks), "cached": len(chunks) - len(todo), "computed": len(todo),
                     "stale": len(cache.stale), "seconds": time.monotonic() - t0, "executor": kind}
