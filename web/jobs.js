// The Jobs view: every job the service holds, newest first, with its name, labels, state,
// progress and CPU-seconds used against the estimate; each opens in the view for its kind.

const $ = (id) => document.getElementById(id);

/** Wires the view; `app` gives the page's helpers and the views jobs open in. */
export function initJobs(app) {
  const { api, show, th, views } = app;
  const { tune, league, sweep } = views;

  /** The view that reads a job of each kind (sweeps, Monte Carlo studies and batches: Sweep). */
  const JOB_VIEWS = { tune: "Tune", league: "League" };

  /** Opens a job from the Jobs view in the view for its kind. */
  async function openJob(job) {
    if (job.kind === "tune") {
      tune.open(job.id);
      show("tune");
    } else if (job.kind === "league") {
      league.want(job.id);
      show("league");
    } else {
      await sweep.open(job.id);
    }
  }

  async function refreshJobs() {
    const list = await api("/v1/jobs").catch((e) => ({ items: [], error: e.message }));
    const table = document.createElement("table");
    table.id = "jobs-list";
    const head = table.createTHead().insertRow();
    head.append(th("id"), th("name"), th("labels"), th("kind"), th("state"), th("progress"), th("CPU-s used / estimated"), th("created"), th(""));
    const body = table.createTBody();
    for (const job of list.items) {
      const row = body.insertRow();
      row.insertCell().textContent = job.id;
      row.insertCell().textContent = job.name ?? "";
      row.insertCell().textContent = Object.entries(job.labels ?? {}).map(([k, v]) => `${k}=${v}`).join(", ");
      row.insertCell().textContent = job.kind;
      row.insertCell().textContent = job.progress.state;
      row.insertCell().textContent = `${job.progress.done} / ${job.progress.total}`;
      const estimate = job.estimated_cpu_s == null ? "–" : job.estimated_cpu_s.toPrecision(3);
      row.insertCell().textContent = `${job.used_cpu_s.toPrecision(3)} / ${estimate}`;
      row.insertCell().textContent = new Date(job.created_at * 1000).toLocaleString();
      const open = document.createElement("button");
      open.type = "button";
      open.textContent = `Open in ${JOB_VIEWS[job.kind] ?? "Sweep"}`;
      open.addEventListener("click", () => openJob(job));
      row.insertCell().append(open);
    }
    $("jobs-table").replaceChildren(table);
    if (list.error) $("jobs-table").append(` (${list.error})`);
  }

  $("refresh-jobs").addEventListener("click", refreshJobs);
  return { refresh: refreshJobs };
}
