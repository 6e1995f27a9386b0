"""``ssp-campaign``: the paper's tables and figure, and the studies past it.

Exit 0 when the campaign ran and wrote its outputs, 2 on unusable input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from firmware_ref.cli_args import guarded, parse_args

EPILOG = """\
campaigns:
{campaigns}

examples:
  ssp-campaign table3                                  # paper scale: 258 satellites, 3 days, 3 latitudes
  ssp-campaign table3 --set satellites=12 --set days=1 --out out/t3-small
  ssp-campaign table4 --set seeds=200 --workers 2
  ssp-campaign oscillator --set lat=60
  ssp-campaign sensitivity --executor tcp://127.0.0.1:8786      # a Dask scheduler you started
  ssp-campaign table3 --options                        # what --set takes for table3

Finished chunks are cached in OUT/cache: run the same command again and an interrupted campaign
resumes (a changed setting recomputes only what it changes; --fresh ignores the cache).
Outputs in OUT (default out/campaign/NAME): records.csv, summary.json, table.md, *.png.
"""


def _campaign_lines() -> str:
    from .definitions import CAMPAIGNS

    return "\n".join(f"  {c.name:12s} {c.description}" for c in CAMPAIGNS.values())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ssp-campaign",
        description="Run a named campaign of emulated passes and solves in parallel, and write its tables "
                    "(CSV, JSON, Markdown) and plots (PNG).",
        epilog=EPILOG.format(campaigns=_campaign_lines()), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", help="campaign name (listed below)")
    p.add_argument("--seed", type=int, default=1, help="campaign seed (default 1): same seed, same records")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="worker processes for --executor process (default: the CPU count)")
    p.add_argument("--executor", default="process",
                   help="process (default), serial, or a Dask scheduler address such as tcp://127.0.0.1:8786")
    p.add_argument("--out", type=Path, help="output folder (default out/campaign/NAME)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a campaign option (see --options); repeatable; lists as 0,30,60")
    p.add_argument("--options", action="store_true", help="print the campaign's options and exit")
    p.add_argument("--fresh", action="store_true", help="ignore cached chunks (they are overwritten)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _fail(msg: str) -> int:
    print(f"ssp-campaign: error: {msg}", file=sys.stderr)
    return 2


def parse_options(campaign, pairs: list[str], seed: int) -> dict:
    """The campaign's defaults with KEY=VALUE overrides, each converted to its default's type."""
    opts = {k: v for k, (v, _h) in campaign.options.items()}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE")
        if key not in opts:
            raise ValueError(f"--set {key}: {campaign.name} has no option {key!r}; known: {', '.join(opts)}")
        default = opts[key]
        try:
            if isinstance(default, list):
                value = [float(x) for x in text.split(",") if x.strip()]
                if not value:
                    raise ValueError
            elif isinstance(default, bool):
                value = text.lower() in ("1", "true", "yes")
            elif isinstance(default, int):
                value = int(text)
            elif isinstance(default, float):
                value = float(text)
            else:
                value = text
        except ValueError:
            raise ValueError(f"--set {key}={text!r}: not a {type(default).__name__}"
                             + (" list (comma-separated)" if isinstance(default, list) else "")) from None
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value < 0:
            raise ValueError(f"--set {key}={text}: must be at least 0")
        opts[key] = value
    opts["seed"] = seed
    return opts


@guarded("ssp-campaign")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(build_parser(), argv)
    from .definitions import CAMPAIGNS, write_records
    from .engine import CampaignError, executor_kind, run_chunks

    if args.name not in CAMPAIGNS:
        return _fail(f"unknown campaign {args.name!r}; known: {', '.join(CAMPAIGNS)}")
    campaign = CAMPAIGNS[args.name]
    if args.options:
        for k, (v, h) in campaign.options.items():
            print(f"  {k:18s} {h} (default {v})")
        return 0
    try:
        opts = parse_options(campaign, args.set, args.seed)
        executor_kind(args.executor)
        chunks = campaign.chunks(opts)
    except (ValueError, CampaignError) as exc:
        return _fail(str(exc))
    if args.workers < 1:
        return _fail(f"--workers {args.workers}: at least 1")
    out = args.out or Path("out") / "campaign" / args.name
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "cache"
    if args.fresh and cache.exists():
        for f in cache.glob("*.json"):
            f.unlink()
    t0 = time.monotonic()
    try:
        records, stats = run_chunks(args.name, chunks, cache, args.executor, args.workers, not args.quiet)
    except CampaignError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        print(f"\nssp-campaign: interrupted; finished chunks are in {cache}: the same command resumes",
              file=sys.stderr)
        return 130
    write_records(records, out / "records.csv")
    drawn_after = time.time()
    md = campaign.report(records, opts, out)
    plots = sorted(p.name for p in out.glob("*.png") if p.stat().st_mtime >= drawn_after - 1.0)
    stats["total_seconds"] = time.monotonic() - t0
    run_line = (f"`ssp-campaign {args.name}" + "".join(f" --set {s}" for s in args.set)
                + (f" --seed {args.seed}" if args.seed != 1 else "") + "`")
    md += (f"\n\nRegenerate: {run_line} ({len(records)} solves in {stats['chunks']} chunks, "
           f"{stats['computed']} computed in {stats['seconds']:.0f} s on {args.workers} {stats['executor']} "
           f"worker(s), {stats['cached']} from the cache)\n")
    (out / "table.md").write_text(md)
    (out / "run.json").write_text(json.dumps({"campaign": args.name, "options": opts, **stats}, indent=1) + "\n")
    print(md)
    print(f"ssp-campaign: wrote {out}/table.md, records.csv, summary.json"
          + (f" and {', '.join(plots)}" if plots else " (this campaign draws no plot)"), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
