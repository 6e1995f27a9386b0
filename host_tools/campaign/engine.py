"""Running a campaign: chunks of work, a cache of finished chunks, and the executors.

A campaign is a list of chunks; a chunk is a module-level function and its keyword arguments
(plain JSON values), so any worker (a local process, a Dask worker on another machine) can import
and run it. A chunk returns a list of records (flat dicts). Each finished chunk is written to the
cache folder at once, under its key, with its arguments: a rerun skips every chunk whose cached
arguments match, so an interrupted campaign resumes where it stopped and a changed setting
recomputes only what it changes. Results come back in chunk order whatever the executor, so the
outputs of a serial, a process-pool and a Dask run are the same.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

CACHE_FORMAT = 1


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
    """One JSON file per finished chunk: {"format", "func", "kwargs", "records"}."""

    def __init__(self, folder: str | Path | None):
        self.folder = Path(folder) if folder is not None else None
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)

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
            return None            # a torn or foreign file: recompute (the write below replaces it)
        same = (data.get("format") == CACHE_FORMAT and data.get("func") == chunk.func
                and data.get("kwargs") == json.loads(json.dumps(chunk.kwargs)))
        return data["records"] if same else None

    def put(self, chunk: Chunk, records: list[dict]) -> None:
        if self.folder is None:
            return
        path = self._path(chunk)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"format": CACHE_FORMAT, "func": chunk.func, "kwargs": chunk.kwargs,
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
        self.stream.write(f"\r{self.name}: [{bar:<{width}s}] {self.done}/{self.total} chunks "
                          f"({self.cached} cached), {elapsed:.0f} s{eta}   ")
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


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
                     "seconds": time.monotonic() - t0, "executor": kind}
