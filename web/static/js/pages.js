// Behaviour shared by every page: filter forms that apply on change, and live run status from the JSON API.

// The run statuses after which nothing changes, as server/lifecycle.py names them (rendered into <body>).
const TERMINAL = new Set(document.body.dataset.terminalStatuses.split(" "));
const live = document.querySelectorAll("[data-live-run]");
// Every followed run is one request per period: long lists poll each run less often (about 2.5 requests/s).
const POLL_MS = 2000 * Math.max(1, live.length / 5);

for (const form of document.querySelectorAll("form[data-autosubmit]")) {
  form.addEventListener("change", () => form.requestSubmit());
}

/** The API's eta_s as a person reads it ("ETA 40 s", "ETA 12 min", "ETA 2 h 05 min"), as the CLI shows it. */
function formatEta(seconds) {
  if (seconds == null) return "";
  const minutes = Math.round(seconds / 60);
  if (seconds < 60) return `ETA ${Math.max(1, Math.round(seconds))} s`;
  if (minutes < 60) return `ETA ${minutes} min`;
  return `ETA ${Math.floor(minutes / 60)} h ${String(minutes % 60).padStart(2, "0")} min`;
}

/** Fraction done and a one-line description of a run's progress, from the API's per-sequence states. */
function describeProgress(run) {
  const total = run.sequences.length || 1;
  // a sequence with a stored result has an error or numbers; pending and running ones have neither yet
  const done = run.sequences.filter((s) => s.status !== "pending" && s.status !== "running").length;
  const running = run.sequences.find((s) => s.status === "running" && s.total);
  // frames_done counts the frames processed so far, 1..total
  const partial = running ? running.frames_done / running.total : 0;
  let text = `${done}/${run.sequences.length} sequences`;
  // from the running sequences' pace so far (server/runs.py run_eta); scoring after the last frame not counted
  if (run.eta_s != null && !TERMINAL.has(run.status)) text += ` · ${formatEta(run.eta_s)}`;
  if (running) text += ` · ${running.sequence}: ${running.stage} frame ${running.frames_done}/${running.total}`;
  if (running && running.ate_cm != null) text += ` · ATE so far ${running.ate_cm.toFixed(2)} cm`;
  return { fraction: (done + partial) / total, text };
}

function setStatus(pill, status) {
  pill.textContent = status;
  pill.className = `status status-${status}`;
}

function render(element, run) {
  const pill = element.querySelector("[data-status]");
  if (pill) setStatus(pill, run.status);
  const slot = element.querySelector("[data-progress]");
  if (slot) {
    const { fraction, text } = describeProgress(run);
    const bar = document.createElement("progress");
    bar.max = 1;
    bar.value = fraction;
    const label = document.createElement("span");
    label.className = "muted";
    label.textContent = ` ${text}`;
    slot.replaceChildren(bar, label);
  }
  for (const seq of run.sequences) {
    const row = element.querySelector(`tr[data-sequence="${CSS.escape(seq.sequence)}"]`);
    if (!row) continue;
    setStatus(row.querySelector("[data-status]"), seq.status);
    const detail = row.querySelector("[data-sequence-progress]");
    const eta = seq.eta_s != null ? `, ${formatEta(seq.eta_s)}` : "";
    if (detail) detail.textContent = seq.status === "running" && seq.total ? ` ${seq.stage} ${seq.frames_done}/${seq.total}${eta}` : "";
  }
}

async function follow(element) {
  const url = element.dataset.liveRun;
  for (;;) {
    try {
      const response = await fetch(url, { headers: { Accept: "application/json" } });
      if (response.ok) {
        const run = await response.json();
        render(element, run);
        if (TERMINAL.has(run.status)) {
          // The final metrics, errors and artifacts are rendered by the server.
          if ("reloadWhenDone" in element.dataset) window.location.reload();
          return;
        }
      }
    } catch {
      // The server may be restarting; keep polling.
    }
    await new Promise((resolve) => setTimeout(resolve, POLL_MS));
  }
}

live.forEach(follow);
