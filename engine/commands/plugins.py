"""`nerfslam plugins`: the installed scene representations F and rendering functions G, with their packages
(engine.plugins; docs/extending.md)."""

from __future__ import annotations

import json


def register(sub) -> None:
    plugins = sub.add_parser("plugins", help="list the installed F and G (built-in and plugins) with their versions")
    plugins.add_argument("--json", action="store_true", help="one JSON list instead of a table")
    plugins.set_defaults(func=plugins_command)


def plugins_command(args) -> int:
    from engine.plugins import FieldPlugin, installed

    rows = []
    for found in installed():
        plugin = found.plugin
        row: dict[str, object] = {
            "kind": "F" if found.group == "field" else "G",
            "type": found.type,
            "label": plugin.label,
            "package": found.distribution,
            "version": found.version,
            "builtin": found.builtin,
            "citation": plugin.citation,
        }
        if isinstance(plugin, FieldPlugin):
            row["structures"] = list(plugin.structures)
            row["parameter_kinds"] = list(plugin.parameter_kinds)
            row["sparse_kinds"] = list(plugin.sparse_kinds)
        else:
            row["needs_gradient"] = plugin.needs_gradient
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    columns = ("kind", "type", "label", "package", "version")
    widths = [max(len(c), *(len(str(r[c])) for r in rows)) for c in columns]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths)).rstrip())
    for row in rows:
        print("  ".join(str(row[c]).ljust(w) for c, w in zip(columns, widths)).rstrip())
    return 0
