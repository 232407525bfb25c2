"""Leaderboards: the current runs of a scenario (or of one of its sequences) on one track, ranked like the
paper's Tables 3 and 4 (docs/rest.md, "Leaderboards"; docs/protocol.md, "Tracks").

One layer a module:
- `build`: the runs and their results read from the database (two SQLAlchemy Core queries) into a `Board`;
- `view`: the board's rows (repeats of one config as one row), ranked and marked, as the API returns them;
- `published`: the paper's own rows (engine/paper/published.json) beside ours;
- `exports`: CSV and LaTeX of a view;
- `cache`: the one cache of built boards, their views and bodies, which the API and the pages read through.

What a board ranks (docs/protocol.md): only official, complete runs of its track. A run is official when its
config changes no protocol key of its track and each of its results covers every frame of its sequence; an
unofficial run is shown in its own block (when asked for), with its reasons, never ranked or marked. A run
with a failed or diverged sequence has no means, ranks or marks and follows the complete rows.
"""
