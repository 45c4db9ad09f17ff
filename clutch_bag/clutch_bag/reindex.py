"""``clutch-bag-reindex BAG``: make a bag whole again after a crash, a full disk or damage.

Reads every readable message of the bag's ``.mcap`` files once (a file without its summary
record by record up to its last whole chunk; a damaged chunk is skipped and the chunks after
it are read), writes them into a new bag folder with its index, summary and
``metadata.yaml`` (every topic kept, also those without messages), and says what it saved
and what was lost: the damaged parts, and the run's states missing at the start, in the
middle and at the end (in the plant's seq and time, against metadata.yaml, the files'
summaries and the plant's stop_time; ``clutch_bag.edges``). ``--in-place`` puts the
repaired bag under the original name and keeps the original files as ``BAG_damaged``. A
failed write (disk full) removes what it began and says so in one line; the original is
never touched then. A recovered bag's folder keeps no disk-space reserve file.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from clutch_bag.bag import BagError, BagWriteError, repair
from clutch_bag.edges import StateSeq, bag_edges
from clutch_bag.storage.reserve import RESERVE_FILE

EXIT_BAD_BAG = 2
EXIT_WRITE_FAILED = 1


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-bag-reindex",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("bag")
    target_group = parser.add_mutually_exclusive_group()
    target_group.add_argument("-o", "--output", help="new folder (default: BAG_repaired)")
    target_group.add_argument("--in-place", action="store_true",
                              help="replace BAG by the repaired bag (the original files are "
                              "kept as BAG_damaged)")
    options = parser.parse_args(args)
    source = Path(options.bag)
    if options.in_place:
        if not source.is_dir():
            print(f"clutch-bag-reindex: {source}: --in-place needs a bag folder",
                  file=sys.stderr)
            return EXIT_BAD_BAG
        kept = source.with_name(source.name + "_damaged")
        if kept.exists():
            print(f"clutch-bag-reindex: {kept} exists already, not overwriting",
                  file=sys.stderr)
            return EXIT_BAD_BAG
        output = source.with_name(f".{source.name}.reindexing")
        shutil.rmtree(output, ignore_errors=True)  # a leftover of an interrupted run
    else:
        output = Path(options.output) if options.output else \
            source.with_name(source.name + "_repaired")
    try:
        states = StateSeq()
        target, reader = repair(source, output=output,
                                file_stem=source.name if options.in_place else None,
                                observe=states.add)
    except BagWriteError as exc:
        print(f"clutch-bag-reindex: cannot write the repaired bag: {exc}; nothing was "
              f"changed", file=sys.stderr)
        return EXIT_WRITE_FAILED
    except BagError as exc:
        print(f"clutch-bag-reindex: {exc}", file=sys.stderr)
        return EXIT_BAD_BAG
    if options.in_place:
        try:
            source.rename(kept)
            target.rename(source)
        except OSError as exc:
            print(f"clutch-bag-reindex: cannot swap the repaired bag in ({exc.strerror}); "
                  f"it is in {target}", file=sys.stderr)
            return EXIT_WRITE_FAILED
        target = source
    state = ("was damaged" if reader.damage else "was truncated" if reader.truncated
             else "was whole")
    counts = ", ".join(f"{t}: {n}" for t, n in sorted(reader.counts.items()))
    print(f"{source} {state}; {sum(reader.counts.values())} messages saved to {target} "
          f"({counts})")
    lost = reader.damage_summary()
    if lost:
        print(f"  lost: {lost}")
    for problem in reader.problems:
        if problem.startswith(("metadata.yaml", RESERVE_FILE)):
            print(f"  note: {problem}")
    edges = bag_edges(states, reader)
    if edges is not None:
        print(f"  states seq {edges.first_seq}-{edges.last_seq}, t = {edges.first_time:.3f}-"
              f"{edges.last_time:.3f} s (plant time)")
        for line in edges.lines():
            print(f"  {line}")
    if options.in_place:
        print(f"  the original files are in {kept}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
