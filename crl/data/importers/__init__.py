"""Importers of other ecosystems' offline datasets into the project's dataset format (`crl.data.format`):
`python -m crl.data.importers.<format> src=... out=...`. Bridge data converts with the Bridge tools' own converter
(docs/data.md). What they share: idempotent writes and the report they print."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crl.data.format import DatasetError, DatasetWriter, open_dataset


def existing_import(out: Path, settings: dict, overwrite: bool, key: str = "import",
                    verb: str = "imported") -> dict | None:
    """Idempotent writes: the report stored under `collection[key]` when `out` already holds a dataset written from
    these `settings` (marked `unchanged`); FileExistsError when it holds another and `overwrite` is false; None when
    there is nothing to keep."""
    if not out.exists() or overwrite:
        return None
    done = open_dataset(out).meta.get("collection", {})
    if {k: done.get(k) for k in settings} == settings:
        return done[key] | {"unchanged": True}
    raise FileExistsError(f"out: {out} holds a dataset {verb} from other data or settings; choose another out or "
                          "pass overwrite=true")


def print_report(out: Path, src: Path, report: dict, summary: str, name: str = "episode") -> int:
    """What an import did, in a few lines: nothing (already done), or its summary and the first skipped items."""
    if report.get("unchanged"):
        print(f"{out}: already imported from {src} with these settings; nothing to do")
        return 0
    print(f"{out}: {summary}; {len(report['skipped'])} skipped")
    for s in report["skipped"][:10]:
        print(f"  skipped {s[name]}: {s['reason']}")
    return 0


class EpisodeImport:
    """The dataset an importer writes, episode by episode, and the report it prints.

    The writer opens at the first episode kept, which gives the shapes; the action space written is the range of the
    data's own actions; the report is stored under `collection["import"]`, which makes a second run with the same
    settings a no-op (`existing_import`). Nothing appears under `out` unless `finish` is reached: an error inside
    the `with` block aborts the partial copy.

        with EpisodeImport(out, task, settings, overwrite) as dataset:
            for ...:
                dataset.skip(episode=e, reason="...")  # or
                dataset.add(frames, states, actions)
            dataset.finish(if_empty=f"src: {src}: no readable episode")
        return dataset.report
    """

    def __init__(self, out: Path, task: str, settings: dict, overwrite: bool):
        self.out, self.task, self.settings, self.overwrite = out, task, settings, overwrite
        self.report: dict = {"episodes": 0, "frames": 0, "skipped": [], "action_low": None, "action_high": None}
        self.writer: DatasetWriter | None = None

    def skip(self, **entry) -> None:
        """An episode left out, with its name and the reason (printed by `print_report`)."""
        self.report["skipped"].append(entry)

    def add(self, frames: np.ndarray, states: np.ndarray, actions: np.ndarray) -> None:
        """One episode: T frames and states, and T actions, or T - 1 when the last frame has none (the format then
        stores zeros there, an action no transition uses)."""
        if self.writer is None:
            self.writer = DatasetWriter(self.out, task=self.task, image_size=frames.shape[1:3],
                                        state_dim=states.shape[1], action_low=actions.min(0),
                                        action_high=actions.max(0), collection=self.settings,
                                        overwrite=self.overwrite)
        lo, hi = actions.min(0), actions.max(0)
        r = self.report
        r["action_low"] = lo if r["action_low"] is None else np.minimum(r["action_low"], lo)
        r["action_high"] = hi if r["action_high"] is None else np.maximum(r["action_high"], hi)
        if len(actions) == len(states) - 1:
            actions = np.concatenate([actions, np.zeros((1, actions.shape[1]), actions.dtype)])
        self.writer.add_episode(image=frames, state=states.astype(np.float32), action=actions.astype(np.float32))
        r["episodes"] += 1
        r["frames"] += len(states)

    def finish(self, if_empty: str) -> None:
        """Publish the dataset, its action space the range seen; DatasetError(`if_empty`) when no episode was kept."""
        if self.writer is None:
            raise DatasetError(if_empty)
        r = self.report
        r["action_low"], r["action_high"] = (np.asarray(r[k]).tolist() for k in ("action_low", "action_high"))
        self.writer.meta["action_space"] = {"low": r["action_low"], "high": r["action_high"]}
        self.writer.meta["collection"]["import"] = r
        self.writer.close()
        self.writer = None

    def __enter__(self) -> EpisodeImport:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.writer is not None:  # not finished: an error, or `finish` never called
            self.writer.abort()
            self.writer = None
