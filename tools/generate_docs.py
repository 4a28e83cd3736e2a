"""Regenerate the reference docs from the code: docs/ros_interface.md and docs/parameters.md.

    .venv/bin/python tools/generate_docs.py            # rewrite the files that changed
    .venv/bin/python tools/generate_docs.py --check    # exit 1 naming the stale files, write nothing

The text comes from :mod:`path_tracking_mpc.analysis.reference_docs` (the records of
``path_tracking_mpc/ros/interface.py``, the ``SCHEMA`` of ``path_tracking_mpc/config.py`` and the
shipped ``config/``); ``test/test_generated_docs.py`` runs the same check.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without the package installed
    sys.path.insert(0, str(ROOT))

from path_tracking_mpc.analysis.reference_docs import stale_reference_docs, write_reference_docs  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if a file is stale")
    ap.add_argument("--docs-dir", default=str(ROOT / "docs"), help="where the files live (default: docs/)")
    args = ap.parse_args(argv)
    docs = Path(args.docs_dir)
    if args.check:
        stale = stale_reference_docs(docs)
        for path in stale:
            print(f"stale: {_shown(path)} (regenerate: .venv/bin/python tools/generate_docs.py)",
                  file=sys.stderr)
        return 1 if stale else 0
    changed = write_reference_docs(docs)
    print("\n".join(f"wrote {_shown(p)}" for p in changed) or "up to date")
    return 0


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


if __name__ == "__main__":
    sys.exit(main())
