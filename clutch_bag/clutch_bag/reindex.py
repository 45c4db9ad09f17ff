"""``clutch-bag-reindex BAG``: make a bag whole again after a crash (SIGKILL, power loss).

Reads every whole message of the bag's ``.mcap`` files (a file without its summary is read
record by record up to its last whole chunk), writes them into a new bag folder with its
index, summary and ``metadata.yaml``, and says how many messages it saved per topic.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from clutch_bag.bag import BagError, read_bag, repair


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-bag-reindex", description=__doc__.split("\n")[0])
    parser.add_argument("bag")
    parser.add_argument("-o", "--output", help="new folder (default: BAG_repaired)")
    parser.add_argument("--in-place", action="store_true",
                        help="replace BAG by the repaired bag (the damaged files are kept "
                        "as BAG_damaged)")
    options = parser.parse_args(args)
    source = Path(options.bag)
    try:
        before = read_bag(source, topics=())
        target = repair(source, output=options.output)
    except BagError as exc:
        print(f"clutch-bag-reindex: {exc}", file=sys.stderr)
        return 2
    if options.in_place:
        damaged = source.with_name(source.name + "_damaged")
        source.rename(damaged)
        shutil.move(str(target), str(source))
        for mcap in source.glob(f"{target.name}_*.mcap"):
            mcap.rename(source / mcap.name.replace(target.name, source.name, 1))
        target = source
        _rewrite_paths(source, target.name)
    state = "was truncated" if before.truncated else "was whole"
    counts = ", ".join(f"{t}: {n}" for t, n in sorted(before.counts.items()))
    print(f"{source} {state}; {sum(before.counts.values())} messages saved to {target} "
          f"({counts})")
    return 0


def _rewrite_paths(folder: Path, old: str) -> None:
    """After an in-place repair the files carry the folder's name again."""
    import yaml

    meta = folder / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    info = doc["rosbag2_bagfile_information"]
    rename = {p: p.replace(old, folder.name, 1) for p in info["relative_file_paths"]}
    info["relative_file_paths"] = [rename[p] for p in info["relative_file_paths"]]
    for entry in info["files"]:
        entry["path"] = rename.get(entry["path"], entry["path"])
    meta.write_text(yaml.safe_dump(doc, sort_keys=False))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
