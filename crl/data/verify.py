"""`python -m crl.data.verify data=<dataset>`: check a dataset and print its content digest.

Opens the dataset (every check `open_dataset` makes), recomputes each field's SHA-256 and compares it with the one
meta.json records. Two machines that collected "the same" dataset can compare the digests this prints: equal
digests mean the same numbers, so a difference between their runs is not the data's. `record=true` writes the
digests into the meta.json of a dataset written before they were recorded (it never changes recorded ones).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from crl.data.format import META_FILE, DatasetError, EpisodeDataset, checked_digests, content_digest, open_dataset


def record_digests(dataset: EpisodeDataset, digests: dict[str, str]) -> bool:
    """Add the fields' digests (`checked_digests`: recomputed and matching whatever is recorded) and
    `content_sha256` to a dataset's meta.json if it lacks any (atomically: the old file is replaced only by a
    complete new one); returns whether it wrote. Recorded digests are never changed."""
    fields = dataset.meta.get("fields", {})
    if "content_sha256" in dataset.meta and all("sha256" in fields.get(name, {}) for name in digests):
        return False
    meta = dict(dataset.meta)
    meta["fields"] = {name: dict(fields.get(name, {})) | {"sha256": digest} for name, digest in digests.items()}
    meta["content_sha256"] = content_digest(digests)
    tmp = dataset.path / f".{META_FILE}.tmp"
    tmp.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, dataset.path / META_FILE)
    return True


def main(argv: list[str] | None = None) -> int:
    from crl.cli import Arg, Tool

    cli = Tool("python -m crl.data.verify", "Check a dataset (its files, fields and recorded digests) and print its "
               "content digest, to compare datasets across machines.", {
                   "data": Arg(Path, help="the dataset folder (meta.json and .npy files)"),
                   "record": Arg(bool, False, help="write the digests into meta.json if it has none"),
               })

    def run(args: dict) -> int:
        dataset = open_dataset(args["data"])
        digests = checked_digests(dataset)  # one pass over the data, however large
        digest, recorded = content_digest(digests), "content_sha256" in dataset.meta
        wrote = args["record"] and record_digests(dataset, digests)
        state = ("matches the digests meta.json records" if recorded else
                 "digests now recorded in meta.json" if wrote else
                 "meta.json records no digests; record=true writes them")
        print(f"{dataset.path}: {dataset.num_frames} frames, {dataset.num_episodes} episodes; "
              f"content_sha256 {digest}: {state}")
        return 0

    return cli.main(argv, run, errors=(DatasetError,))


if __name__ == "__main__":
    sys.exit(main())
