// Behaviour shared by every page: filter forms that apply on change, and live run status from the JSON API.

// The run statuses after which nothing changes, as server/lifecycle.py names them (rendered into <body>).
const TERMINAL = new Set(document.body.dataset.terminalStatuses.split(" "));
const live = document.querySelectorAll("[data-live-run]");
// Every followed run is one request per period: long lists poll each run less often (about 2.5 requests/s).
const POLL_MS = 2000 * Math.max(1, live.length / 5);

for (const form of document.querySelectorAll("form[data-autosubmit]")) {
  form.addEventListener("change", () => form.requestSubmit());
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
    if (detail) detail.textContent = seq.status === "running" && seq.total ? ` ${seq.stage} ${seq.frames_done}/${seq.total}` : "";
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
