"""``phonepose archive …``: look after the recordings folder from the command line.

- ``reindex``: rebuild the SQLite index from the trial folders (safe while the server runs).
- ``recover``: what the server does when it starts (format migration, trials a crash left
  "recording" marked "interrupted", damaged sample files cut back to the last whole record,
  the cut-off bytes kept beside them), plus a record-by-record check of every other trial.
  Run it with the server stopped: a trial being recorded would be marked interrupted.

Each prints one JSON object on stdout; exit 2 when the folder cannot be used.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from phonepose.archive import Archive, ArchiveError
from phonepose.settings import SettingsError, load_settings

EXIT_BAD_INPUT = 2


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser("archive", help="rebuild the trial index, recover damaged trials")
    parser.add_argument("action", choices=["reindex", "recover"])
    parser.add_argument(
        "--recordings",
        default=None,
        help="the trial archive folder (default: PHONEPOSE_RECORDINGS or ./recordings)",
    )


def _root(args: argparse.Namespace) -> Path:
    if args.recordings is not None:
        return Path(args.recordings)
    return load_settings().recordings


def run(args: argparse.Namespace) -> int:
    try:
        root = _root(args)
    except SettingsError as error:
        sys.stderr.write(f"phonepose: {error}\n")
        return EXIT_BAD_INPUT
    if not root.is_dir():
        sys.stderr.write(f"phonepose: {root} is not a folder\n")
        return EXIT_BAD_INPUT
    archive = Archive(root)
    out: dict[str, Any]
    try:
        if args.action == "reindex":
            out = {"recordings": str(root), "indexed": archive.reindex()}
        else:
            recovered = archive.open()
            seen = {meta["trial_id"] for meta in recovered}
            for meta in archive.trials():
                if meta["trial_id"] not in seen:
                    checked = archive.verify(meta["trial_id"])
                    if checked.get("recovered") != meta.get("recovered"):
                        recovered.append(checked)
            out = {
                "recordings": str(root),
                "trials": len(archive.trials()),
                "recovered": [
                    {
                        "trial_id": meta["trial_id"],
                        "status": meta["status"],
                        "samples": meta["samples"],
                        **({"repair": meta["recovered"]} if "recovered" in meta else {}),
                    }
                    for meta in recovered
                ],
            }
    except ArchiveError as error:
        sys.stderr.write(f"phonepose: {error}\n")
        return EXIT_BAD_INPUT
    finally:
        archive.close()
    sys.stdout.write(json.dumps(out, indent=2) + "\n")
    return 0
