"""Server paths out of what a run stored (errors, logs) before it leaves the service
(docs/rest.md "Leaderboards and downloads", where a failed sequence's log is described).

A failed sequence's error and its log name files where they lie: under the data directory, the artifact
root or a registered dataset root. The API hands them out with those prefixes made relative (`artifacts/...`,
`<dataset tiny>/plane-a`), so a reader learns where a file is in the service's own layout and nothing of the
host's.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import models
from server.settings import Settings


CODE_ROOT = Path(__file__).resolve().parents[1]  # a traceback names the service's own files


def path_names(settings: Settings, session: Session) -> list[tuple[str, str]]:
    """(absolute prefix with its trailing slash, what replaces it), longest first, so a folder inside
    another is replaced by its own name: the service's folders, the datasets, and the code, Python and home
    folders a traceback names."""
    named = [
        (settings.data_dir, ""),
        (settings.artifact_root, "artifacts/"),
        (settings.generated_root, "datasets/"),
    ]
    named += [(Path(d.root), f"<dataset {d.name}>/") for d in session.scalars(select(models.Dataset))]
    named += [(CODE_ROOT, "<code>/"), (Path(sys.prefix), "<python>/"), (Path(sys.base_prefix), "<python>/")]
    named.append((Path.home(), "<home>/"))
    pairs: dict[str, str] = {}
    for path, name in named:
        for form in {str(path.absolute()), str(path.resolve())}:
            if len(form) > 1:  # never "/" itself
                pairs.setdefault(form.rstrip("/") + "/", name)
    return sorted(pairs.items(), key=lambda p: -len(p[0]))


def relative(text: str | None, names: list[tuple[str, str]]) -> str | None:
    if text is None:
        return None
    for prefix, name in names:
        text = text.replace(prefix, name)
        text = text.replace(prefix.rstrip("/"), name.rstrip("/") or ".")  # the folder itself
    return text
