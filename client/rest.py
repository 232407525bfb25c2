"""`nerfslam submit` and `nerfslam results`: a client of a remote service, through its REST API only
(docs/rest.md, "Submit, follow, cancel, rerun" and "Leaderboards and downloads").

`submit` validates every run it is asked for (`POST /runs/validate`) before it sends any, so a sweep with one
bad combination stores nothing; then it submits each (`POST /runs` with an Idempotency-Key, so a retried
request does not queue a run twice), follows them with a progress bar and prints their board rows.
`results` downloads a run's artifacts, streamed and checked against the sizes and SHA-256 the API lists.
Every refusal is one `ClientError` whose message names the flag or field and the fix, and whose `code` is the
command's exit status (EXIT_*; docs/rest.md, "The command-line client").
"""

from __future__ import annotations

import hashlib
import itertools
import os
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import re

import httpx

from engine import presets
from engine.artifacts import ARTIFACTS

EXIT_DONE = 0  # every run succeeded / every file downloaded
EXIT_RUN_FAILED = 1  # a followed run ended partial, failed or cancelled
EXIT_USAGE = 2  # a bad flag, or the service refused what was asked (404, 409, 413, 422)
EXIT_SERVICE = 3  # the service is unreachable, is not a nerfslam service, refused the token or failed
EXIT_LIMITED = 4  # over a quota or rate limit (429) for longer than --max-wait

DEFAULT_URL = "http://127.0.0.1:8000"  # where `nerfslam serve` listens
API = "/api/v1"
TERMINAL = frozenset({"succeeded", "partial", "failed", "cancelled"})  # server.lifecycle.TERMINAL, as JSON
STORED = frozenset({"succeeded", "diverged", "failed"})  # a sequence whose result is stored
RETRIES_429 = 5  # waits on Retry-After before giving up
SLUG = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")  # a sequence's slug, as the service names its folders
REWRITTEN = frozenset(
    {"log"}
)  # the service rewrites the paths in a log (docs/rest.md): its digest is the stored file's
MAX_REDIRECTS = 5


class ClientError(Exception):
    """A refusal or failure the client prints as one message and turns into its exit status."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def service_url(url: str) -> str:
    """The service's base URL (scheme and host, no trailing slash or /api/v1), or a usage error naming --url."""
    fix = f"give the service's address, e.g. --url {DEFAULT_URL} (or NERFSLAM_URL)"
    try:
        parsed = httpx.URL(url.strip())
    except (httpx.InvalidURL, TypeError):
        raise ClientError(f"--url {url!r} is not a URL; {fix}", EXIT_USAGE) from None
    if parsed.scheme not in ("http", "https") or not parsed.host:
        raise ClientError(f"--url {url!r} is not an http(s) URL with a host; {fix}", EXIT_USAGE)
    base = str(parsed.copy_with(query=None, fragment=None)).rstrip("/")
    return base.removesuffix(API)


def _detail(resp: httpx.Response) -> str:
    """The service's `detail` as text: a 422's entries one per line (`field: msg`), else the message."""
    try:
        detail = resp.json().get("detail")
    except (ValueError, AttributeError):
        return resp.text[:300] or resp.reason_phrase
    if isinstance(detail, list):
        return "\n".join(f"  {d.get('field', '?')}: {d.get('msg', d)}" for d in detail if isinstance(d, dict))
    return str(detail)


def _retry_after(resp: httpx.Response) -> float | None:
    try:
        return max(0.0, float(resp.headers["Retry-After"]))
    except (KeyError, ValueError):
        return None


def refusal(resp: httpx.Response, what: str) -> ClientError:
    """The ClientError for a response that is not a success: what was refused, the service's reason, the fix."""
    status, detail = resp.status_code, _detail(resp)
    if status == 401:
        return ClientError(
            f"{what}: the service refused the token (401: {detail}); pass a live token with --token or "
            "NERFSLAM_TOKEN (`nerfslam tokens create` on the service's machine makes one)",
            EXIT_SERVICE,
        )
    if status == 403:
        return ClientError(f"{what}: not allowed for this token (403: {detail})", EXIT_SERVICE)
    if status == 429:
        wait = _retry_after(resp)
        when = f"retry after {wait:.0f} s" if wait is not None else "retry later"
        return ClientError(
            f"{what}: over a limit of the service (429: {detail}); {when}, or raise --max-wait", EXIT_LIMITED
        )
    if status == 422:
        return ClientError(f"{what}: the service found invalid input (422):\n{detail}", EXIT_USAGE)
    if 400 <= status < 500:
        return ClientError(f"{what}: refused ({status}: {detail})", EXIT_USAGE)
    return ClientError(f"{what}: the service failed ({status}: {detail}); see its log", EXIT_SERVICE)


class OriginToken(httpx.Auth):
    """The bearer token on requests to the service's own origin (scheme, host, port) only: a URL a response
    names elsewhere never sees it (docs/rest.md, "The command-line client")."""

    def __init__(self, base: str, token: str | None) -> None:
        self.origin, self.token = _origin(httpx.URL(base)), token

    def auth_flow(self, request: httpx.Request):
        if self.token is not None and _origin(request.url) == self.origin:
            request.headers["Authorization"] = f"Bearer {self.token}"
        yield request


def _origin(url: httpx.URL) -> tuple[str, str, int | None]:
    return url.scheme, url.host, url.port or {"http": 80, "https": 443}.get(url.scheme)


class Service:
    """The REST API of one service: JSON requests, 429s waited out up to `max_wait_s`, every failure a
    ClientError. The token goes to the service's origin alone (OriginToken); `plain` is a client without it,
    for the signed URLs downloads are redirected to."""

    def __init__(self, url: str, token: str | None, *, timeout_s: float = 60.0, max_wait_s: float = 60.0) -> None:
        self.base = service_url(url)
        self.token = token or None
        self.max_wait_s = max_wait_s
        self.http = httpx.Client(base_url=self.base + API, auth=OriginToken(self.base, self.token), timeout=timeout_s)
        self.plain = httpx.Client(timeout=timeout_s, follow_redirects=True, max_redirects=MAX_REDIRECTS)

    def close(self) -> None:
        self.http.close()
        self.plain.close()

    def _unreachable(self, exc: httpx.HTTPError) -> ClientError:
        reason = "connection refused" if isinstance(exc, httpx.ConnectError) else type(exc).__name__
        return ClientError(
            f"cannot reach the service at {self.base} ({reason}: {exc}); start it (`nerfslam serve`) or fix --url "
            "(or NERFSLAM_URL)",
            EXIT_SERVICE,
        )

    def request(
        self, method: str, path: str, what: str, *, accept: tuple[int, ...] = (), **kwargs: Any
    ) -> httpx.Response:
        """One request; a 429 is retried after its Retry-After while that fits in max_wait_s. An error status
        in `accept` comes back to the caller, any other raises a ClientError saying `what` was refused."""
        waited = 0.0
        for _ in range(RETRIES_429 + 1):
            try:
                resp = self.http.request(method, path, **kwargs)
            except httpx.HTTPError as exc:
                raise self._unreachable(exc) from None
            wait = _retry_after(resp) if resp.status_code == 429 else None
            if wait is None or waited + wait > self.max_wait_s:
                break
            print(f"{what}: over a limit of the service ({_detail(resp)}); waiting {wait:.0f} s", file=sys.stderr)
            time.sleep(wait)
            waited += wait
        if resp.status_code >= 400 and resp.status_code not in accept:
            raise refusal(resp, what)
        return resp

    def json(self, method: str, path: str, what: str, **kwargs: Any) -> Any:
        resp = self.request(method, path, what, **kwargs)
        try:
            return resp.json()
        except ValueError:
            raise ClientError(
                f"{what}: {self.base} answered no JSON; is --url a nerfslam service?", EXIT_SERVICE
            ) from None

    def check_health(self) -> None:
        """Fail early, and plainly, when --url is no nerfslam service."""
        try:
            resp = self.http.get("/health")
        except httpx.HTTPError as exc:
            raise self._unreachable(exc) from None
        if resp.status_code != 200:
            raise ClientError(
                f"{self.base}{API}/health answered {resp.status_code}: is --url (or NERFSLAM_URL) a nerfslam service?",
                EXIT_SERVICE,
            )

    def need_token(self) -> None:
        if self.token is None:
            raise ClientError(
                "submitting needs a token: pass --token or set NERFSLAM_TOKEN (`nerfslam tokens create` on the "
                "service's machine makes one)",
                EXIT_USAGE,
            )


# ------------------------------------------------------------------------------------------------ the sweep


def _split_values(text: str) -> list[str]:
    """`a,b,[1,2]` -> ["a", "b", "[1,2]"]: commas inside brackets or braces belong to a value."""
    values, depth, start = [], 0, 0
    for i, char in enumerate(text):
        depth += char in "[{"
        depth -= char in "]}"
        if char == "," and depth == 0:
            values.append(text[start:i])
            start = i + 1
    values.append(text[start:])
    return [v.strip() for v in values]


def parse_grid(items: list[str]) -> list[tuple[str, list[str]]]:
    """`--grid KEY=V1,V2 ...` -> [(KEY, [V1, V2]), ...]; a usage error naming the item that is malformed."""
    axes: list[tuple[str, list[str]]] = []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        values = _split_values(raw) if sep else []
        if not key or not values or any(not v for v in values):
            raise ClientError(
                f"--grid {item!r} must look like key.path=value1,value2, e.g. --grid field.type=dense,triplane",
                EXIT_USAGE,
            )
        if len(set(values)) != len(values):
            raise ClientError(f"--grid {item!r} lists a value twice", EXIT_USAGE)
        if any(key == k for k, _ in axes):
            raise ClientError(f"--grid names {key!r} twice; give its values once, comma-separated", EXIT_USAGE)
        axes.append((key, values))
    return axes


def combinations(axes: list[tuple[str, list[str]]]) -> list[list[str]]:
    """One override list per combination of the grid's values, in the order given (a single [] without a grid)."""
    return [
        [f"{key}={value}" for (key, _), value in zip(axes, combo)] for combo in itertools.product(*(v for _, v in axes))
    ]


@dataclass
class Planned:
    """One run to submit: its request body and the grid overrides that made it."""

    body: dict[str, Any]
    grid: list[str]


def plan(
    name: str,
    scenario: str,
    *,
    preset: str | None,
    config: dict[str, Any] | None,
    overrides: list[str],
    grid: list[str],
    sequences: list[str] | None,
    description: str,
) -> list[Planned]:
    """The request bodies of `POST /runs`, one per grid combination; a grid combination's overrides come after
    --set's, so they win, and name the run: `NAME (field.type=dense, renderer.type=sdf_direct)`."""
    planned = []
    for combo in combinations(parse_grid(grid)):
        body: dict[str, Any] = {
            "method_name": f"{name} ({', '.join(combo)})" if combo else name,
            "description": description,
            "scenario": scenario,
            "overrides": [*overrides, *combo],
        }
        body.update({"preset": preset} if config is None else {"config": config})
        if sequences:
            body["sequences"] = sequences
        planned.append(Planned(body, combo))
    return planned


def _flag_of(issue_field: str, planned: Planned, overrides: list[str]) -> str:
    """Which flag set the key a 422 entry names (`config.field.typo` <- --grid field.typo=...), or ''."""
    key = issue_field.removeprefix("config.")
    for flag, items in (("--grid", planned.grid), ("--set", overrides)):
        if any(item.partition("=")[0].strip() == key for item in items):
            return f" (from {flag} {key}=...)"
    return ""


def validate_all(service: Service, planned: list[Planned], overrides: list[str]) -> None:
    """Every body through /runs/validate (no token needed); all refusals in one usage error, before anything
    is submitted."""
    problems = []
    for p in planned:
        name = p.body["method_name"]
        resp = service.request("POST", "/runs/validate", f"validating {name!r}", accept=(422,), json=p.body)
        if resp.status_code != 422:
            continue
        entries = resp.json().get("detail")
        if not isinstance(entries, list):
            entries = [{"field": "body", "msg": entries}]
        lines = [
            f"  {d.get('field', '?')}: {d.get('msg')}{_flag_of(str(d.get('field', '')), p, overrides)}"
            for d in entries
            if isinstance(d, dict)
        ]
        problems.append(f"{name!r}:\n" + "\n".join(lines))
    if problems:
        raise ClientError(
            f"{len(problems)} of {len(planned)} runs do not validate; nothing was submitted:\n" + "\n".join(problems),
            EXIT_USAGE,
        )


def submit_all(service: Service, planned: list[Planned]) -> list[dict[str, Any]]:
    """POST /runs for each body; the runs as the API returns them. One Idempotency-Key per run of this
    invocation: a request retried after a 429 returns the run it queued instead of queueing another."""
    batch = uuid.uuid4().hex[:12]
    runs = []
    for i, p in enumerate(planned):
        name = p.body["method_name"]
        run = service.json(
            "POST", "/runs", f"submitting {name!r}", json=p.body, headers={"Idempotency-Key": f"submit-{batch}-{i}"}
        )
        print(f"submitted run {run['id']}: {name} -> {service.base}{run['url']}", flush=True)
        if run.get("protocol_changes"):  # accepted, but its boards show it apart (docs/protocol.md, Tracks)
            changed = ", ".join(run["protocol_changes"])
            print(
                f"  unofficial on the {run.get('track')} track, never ranked: it changes {changed}",
                file=sys.stderr,
                flush=True,
            )
        runs.append(run)
    return runs


# ------------------------------------------------------------------------------------------ following runs


def progress(run: dict[str, Any]) -> float:
    """Sequences done, a running one counted by its frames (frames_done / total), in 0..len(sequences)."""
    done = 0.0
    for q in run["sequences"]:
        if q["status"] in STORED:
            done += 1.0
        elif q.get("frames_done") and q.get("total"):
            done += min(q["frames_done"] / q["total"], 0.99)  # meshing and scoring follow the last frame
    return done


def format_eta(seconds: float | None) -> str:
    """The API's eta_s as a person reads it ("ETA 40 s", "ETA 12 min", "ETA 2 h 05 min"); "" without one."""
    if seconds is None:
        return ""
    minutes = round(seconds / 60)
    if seconds < 60:
        return f"ETA {max(1, round(seconds))} s"
    if minutes < 60:
        return f"ETA {minutes} min"
    return f"ETA {minutes // 60} h {minutes % 60:02d} min"


def _status_line(run: dict[str, Any]) -> str:
    """Whole sequences stored of all, the run's ETA, then what runs now."""
    stored = sum(q["status"] in STORED for q in run["sequences"])
    parts = [f"{stored}/{len(run['sequences'])} sequences"]
    if run["status"] not in TERMINAL and run.get("eta_s") is not None:
        parts.append(format_eta(run["eta_s"]))
    return ", ".join([*parts, _activity(run)])


def _activity(run: dict[str, Any]) -> str:
    running = [q for q in run["sequences"] if q["status"] == "running"]
    if not running:
        return run["status"]
    q = running[0]
    frames = f" {q['frames_done']}/{q['total']}" if q.get("frames_done") and q.get("total") else ""
    stage = f" {q['stage']}" if q.get("stage") else ""
    return f"{run['status']}: {q['sequence']}{frames}{stage}"


def follow(service: Service, runs: list[dict[str, Any]], poll_s: float) -> list[dict[str, Any]]:
    """Poll every run until it ends, one progress bar each (on stderr); the runs' final views."""
    from tqdm import tqdm

    bars = {
        run["id"]: tqdm(
            total=len(run["sequences"]),
            desc=f"run {run['id']}",
            position=i,
            file=sys.stderr,
            bar_format="{desc}: {percentage:3.0f}%|{bar:20}| [{elapsed}] {postfix}",
        )
        for i, run in enumerate(runs)
    }
    latest = {run["id"]: run for run in runs}
    try:
        while True:
            for run_id, run in latest.items():
                if run["status"] not in TERMINAL:
                    latest[run_id] = run = service.json("GET", f"/runs/{run_id}", f"reading run {run_id}")
                bar = bars[run_id]
                bar.n = len(run["sequences"]) if run["status"] in TERMINAL else progress(run)
                bar.set_postfix_str(_status_line(run), refresh=False)
                bar.refresh()
            if all(run["status"] in TERMINAL for run in latest.values()):
                return [latest[run["id"]] for run in runs]
            time.sleep(poll_s)
    except KeyboardInterrupt:
        going = [str(i) for i, run in latest.items() if run["status"] not in TERMINAL]
        print(f"\nstopped following; runs {', '.join(going)} keep going on {service.base}", file=sys.stderr)
        raise
    finally:
        for bar in bars.values():
            bar.close()


def _rows_of(board: dict[str, Any], run_id: int) -> list[dict[str, Any]]:
    """The board rows (ranked or unofficial) that hold a run: its own, or the row of its repeats."""
    return [
        row for row in [*board["rows"], *board.get("unofficial", [])] if run_id in row.get("run_ids", [row["run_id"]])
    ]


def board_rows(service: Service, runs: list[dict[str, Any]]) -> str:
    """The runs' rows of their scenario's board on their track (format_board), unofficial ones saying why they
    are not ranked; a run that is not on it (it ran some of the sequences, or failed) by its rows on the
    sequences' boards, or by why it ended."""
    out = []
    for scenario, track in dict.fromkeys((run["scenario"], run.get("track")) for run in runs):
        mine = [run for run in runs if run["scenario"] == scenario and run.get("track") == track]
        query = f"?track={track}&unofficial=true" if track else "?unofficial=true"
        board = service.json("GET", f"/leaderboards/{scenario}{query}", f"reading the board of {scenario!r}")
        rows = list({id(row): row for run in mine for row in _rows_of(board, run["id"])}.values())
        if rows:
            out.append(
                f"board of {scenario} ({board.get('track', track)} track):\n{format_board({'columns': board['columns'], 'rows': rows})}"
            )
        for run in mine:
            if _rows_of(board, run["id"]):
                continue
            reason = f": {run['failure_reason']}" if run.get("failure_reason") else ""
            out.append(
                f"run {run['id']} ({run['method_name']}) ended {run['status']}{reason}; not on the {scenario} board"
            )
            for q in run["sequences"]:
                if q["status"] not in ("succeeded", "diverged"):
                    continue
                seq_board = service.json(
                    "GET",
                    f"/leaderboards/{scenario}/sequences/{q['sequence']}{query}",
                    f"reading the board of {q['sequence']!r}",
                )
                seq_rows = _rows_of(seq_board, run["id"])
                if seq_rows:
                    table = format_board({"columns": seq_board["columns"], "rows": seq_rows})
                    out.append(f"board of {scenario} / {q['sequence']}:\n{table}")
    return "\n\n".join(out)


def format_board(board: dict) -> str:
    """A plain-text leaderboard: one row per run (or per config, `n` runs), * best, + second, ~ third, top-5 marks
    after the name; an unofficial row says why it is not ranked."""
    symbol = {"best": "*", "second": "+", "third": "~", None: " "}
    cols = board["columns"]
    heads = [f"{c['label']} [{c['unit']}]{'v' if c['direction'] == 'lower' else '^'}" for c in cols]
    rows = []
    for row in board["rows"]:
        name = row["method_name"] + (f" ^{row['top_mark']}" if row["top_mark"] else "")
        name += f" (n={row['n']})" if row.get("n", 1) > 1 else ""
        reasons = row.get("unofficial_reasons") or []
        name += f" [unofficial, not ranked: {'; '.join(reasons)}]" if reasons else ""
        cells = []
        for c in cols:
            cell = row["cells"][c["key"]]
            text = "-" if cell["value"] is None else f"{cell['value']:.{c['precision']}f}"
            cells.append(text + symbol[cell["mark"]])
        rows.append([f"#{row['run_id']}", name, *cells])
    table = [["run", "method", *heads], *rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    return "\n".join(
        "  ".join(v.rjust(w) if i > 1 else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths))) for r in table
    )


# ------------------------------------------------------------------------------------------------ downloads


@dataclass
class Downloaded:
    path: Path
    bytes: int
    checked: bool  # size and SHA-256 matched the API's listing (a log is rewritten by the server: not checked)


class Forbidden(ClientError):
    """A file this token may not read (401 or 403): skipped with a warning, the rest downloaded."""


def download(service: Service, url: str, dest: Path, expected_bytes: int, sha256: str | None) -> Downloaded:
    """Stream one artifact to `dest` (through a .part file, renamed at the end), never more than the listed
    `expected_bytes`; with `sha256`, a size or digest that differs is an error that leaves no file. A redirect
    (a signed URL of the artifact store, docs/rest.md) is followed without the token. Forbidden for a file
    this token may not read."""
    part = dest.with_name(dest.name + ".part")
    digest, received = hashlib.sha256(), 0
    try:
        with _artifact_stream(service, url) as resp:
            if resp.status_code in (401, 403):
                resp.read()
                raise Forbidden(str(refusal(resp, f"downloading {url}")), EXIT_SERVICE)
            if resp.status_code >= 400:
                resp.read()
                raise refusal(resp, f"downloading {url}")
            with part.open("wb") as f:
                for chunk in resp.iter_bytes(1 << 20):
                    received += len(chunk)
                    if received > expected_bytes:
                        raise ClientError(
                            f"{url} sent more than the {expected_bytes} bytes the run's results list; stopped",
                            EXIT_SERVICE,
                        )
                    digest.update(chunk)
                    f.write(chunk)
        if sha256 is not None and (received != expected_bytes or digest.hexdigest() != sha256):
            raise ClientError(
                f"{url}: got {received} bytes with SHA-256 {digest.hexdigest()[:12]}..., the results list "
                f"{expected_bytes} bytes with {sha256[:12]}...; download it again",
                EXIT_SERVICE,
            )
        part.replace(dest)
    except httpx.HTTPError as exc:
        raise service._unreachable(exc) from None
    finally:
        part.unlink(missing_ok=True)
    return Downloaded(dest, received, sha256 is not None)


@contextmanager
def _artifact_stream(service: Service, url: str) -> Iterator[httpx.Response]:
    """The artifact's response: from the service, or, where it redirects, from where it points, asked without
    the token (the redirect's URL carries its own signature)."""
    with service.http.stream("GET", url.removeprefix(API)) as resp:
        location = resp.headers.get("location") if resp.is_redirect else None
        if location is None:
            yield resp
            return
    with service.plain.stream("GET", resp.url.join(location)) as redirected:
        yield redirected


def fetch_results(service: Service, run_id: int, out: Path, kinds: set[str] | None) -> Iterator[Downloaded | str]:
    """Every artifact of a run into out/<sequence>/<file name> (engine.artifacts.ARTIFACTS); a line for each
    file skipped (one this token may not read, such as another user's log, with the service's reason)."""
    results = service.json("GET", f"/runs/{run_id}/results", f"reading the results of run {run_id}")
    if not results:
        yield f"run {run_id} has no stored results yet (GET {API}/runs/{run_id} shows its progress)"
        return
    for seq in results:
        if not SLUG.match(seq["sequence"]):  # a folder name from the network: no `..`, no slash
            raise ClientError(f"the service named a sequence {seq['sequence']!r}; refusing to write it", EXIT_SERVICE)
        folder = out / seq["sequence"]
        folder.mkdir(parents=True, exist_ok=True)
        for art in seq["artifacts"]:
            kind = art["kind"]
            if kind not in ARTIFACTS or (kinds is not None and kind not in kinds):
                continue
            dest = folder / ARTIFACTS[kind].filename
            try:
                yield download(service, art["url"], dest, art["bytes"], None if kind in REWRITTEN else art["sha256"])
            except Forbidden as exc:
                hint = "" if service.token is not None else " (pass --token)"
                yield f"warning: skipped {dest}: {exc}{hint}"


# ------------------------------------------------------------------------------------------------ commands


def _service(args, *, need_token: bool = False) -> Service:
    service = Service(args.url, args.token, max_wait_s=args.max_wait)
    if need_token:
        service.need_token()
    service.check_health()
    return service


def _config_layer(path: Path | None) -> dict[str, Any] | None:
    from engine.config_file import read_config_file
    from engine.errors import ConfigError

    if path is None:
        return None
    try:
        return read_config_file(path)
    except ConfigError as exc:
        raise ClientError(f"--config: {exc}", EXIT_USAGE) from None


def run_submit(args) -> int:
    """`nerfslam submit`: validate all, submit all, follow them, print their rows; the exit status."""
    try:
        config = _config_layer(args.config)
        planned = plan(
            args.name,
            args.scenario,
            preset=None if config is not None else (args.preset or "paper"),
            config=config,
            overrides=args.overrides,
            grid=args.grid,
            sequences=args.sequences.split(",") if args.sequences else None,
            description=args.description,
        )
        service = _service(args, need_token=True)
        try:
            validate_all(service, planned, args.overrides)
            runs = submit_all(service, planned)
            if args.no_follow:
                return EXIT_DONE
            final = follow(service, runs, args.poll)
            print(board_rows(service, final), flush=True)
        finally:
            service.close()
    except ClientError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.code
    failed = [run for run in final if run["status"] != "succeeded"]
    for run in failed:
        print(f"run {run['id']} ended {run['status']}: {run.get('failure_reason') or ''}", file=sys.stderr)
    return EXIT_RUN_FAILED if failed else EXIT_DONE


def run_results(args) -> int:
    """`nerfslam results RUN --out DIR`: download its artifacts, checked; the exit status."""
    kinds = set(args.kinds.split(",")) if args.kinds else None
    try:
        unknown = sorted(kinds - set(ARTIFACTS)) if kinds else []
        if unknown:
            raise ClientError(f"--kinds: unknown {', '.join(unknown)}; kinds: {', '.join(ARTIFACTS)}", EXIT_USAGE)
        service = _service(args)
        try:
            total = 0
            for item in fetch_results(service, args.run, args.out, kinds):
                if isinstance(item, str):
                    print(item, file=sys.stderr if item.startswith("warning:") else sys.stdout)
                    continue
                total += 1
                check = "size and SHA-256 checked" if item.checked else "paths rewritten by the server: not checked"
                print(f"{item.path} ({item.bytes} bytes, {check})", flush=True)
            print(f"{total} files of run {args.run} in {args.out}")
        finally:
            service.close()
    except ClientError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.code
    return EXIT_DONE


def _connection_flags(parser) -> None:
    parser.add_argument(
        "--url",
        default=os.environ.get("NERFSLAM_URL", DEFAULT_URL),
        help=f"the service's address (default $NERFSLAM_URL or {DEFAULT_URL})",
    )
    parser.add_argument(
        "--token",
        default=os.environ.get("NERFSLAM_TOKEN"),
        help="a bearer token (default $NERFSLAM_TOKEN; the variable keeps it out of the process list)",
    )
    parser.add_argument(
        "--max-wait", type=float, default=60.0, metavar="S", help="longest wait on a 429's Retry-After (default 60)"
    )


def register(sub) -> None:
    """Add `submit` and `results` to the `nerfslam` parser (the `nerfslam.commands` entry point `client`)."""
    submit = sub.add_parser(
        "submit",
        help="submit runs to a remote service (a config or preset, or a --grid sweep), follow them, print their rows",
        description="Exit status: 0 every run succeeded (or --no-follow), 1 a run ended partial, failed or "
        "cancelled, 2 a bad flag or a refused submission (nothing is submitted), 3 the service is unreachable or "
        "refused the token, 4 over a quota or rate limit for longer than --max-wait.",
    )
    _connection_flags(submit)
    submit.add_argument("--name", required=True, help="the method's name on the board (a --grid run adds its values)")
    submit.add_argument("--scenario", required=True, help="e.g. lab, practical, demo-lab")
    submit.add_argument("--sequences", help="comma-separated subset of the scenario's sequences (default all)")
    source = submit.add_mutually_exclusive_group()
    source.add_argument(
        "--preset",
        choices=presets.names(),
        help="a named config of the engine (engine.presets; default: paper, quick is minutes per sequence on a CPU)",
    )
    source.add_argument("--config", type=Path, help="a YAML/JSON config file (over the paper defaults)")
    submit.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one key of the config, e.g. --set tracking.iters=10 (repeatable)",
    )
    submit.add_argument(
        "--grid",
        nargs="+",
        default=[],
        metavar="KEY=V1,V2",
        help="a sweep: one run per combination of the values, e.g. --grid field.type=dense,triplane "
        "renderer.type=sdf_direct,sdf_density (4 runs)",
    )
    submit.add_argument("--description", default="", help="shown on the run's page")
    submit.add_argument("--no-follow", action="store_true", help="return once the runs are queued")
    submit.add_argument("--poll", type=float, default=2.0, metavar="S", help="seconds between progress reads")
    submit.set_defaults(func=run_submit)

    results = sub.add_parser(
        "results",
        help="download a run's artifacts from a remote service (checked against the listed sizes and SHA-256)",
        description="Exit status: 0 downloaded, 2 a bad flag or no such run, 3 the service is unreachable, "
        "refused the token or sent a file that does not match its listing.",
    )
    _connection_flags(results)
    results.add_argument("run", type=int, help="the run's id")
    results.add_argument("--out", type=Path, required=True, help="folder for <sequence>/<file> (created)")
    results.add_argument("--kinds", help="comma-separated artifact kinds (default all): mesh, metrics, ...")
    results.set_defaults(func=run_results)
