"""Scale benchmark (`make bench`, section "scale"; alone: `python benchmarks/run.py scale`).

1. `mrhmm synth --takes 10000 --workers 2` (about 1.09 million frames); target ≤ 5 min on the 2-core machine.
2. `mrhmm train` (model + plain-HMM baseline, as the command does) on the first takes of that corpus making 10⁴, 10⁵
   and 10⁶ frames, in-process and with `--workers 2`, each with the feature store cold (first run) and warm:
   wall time, time per frame, the time per EM iteration and of its E-step (one pass over the takes, in-process or
   on the cluster; the iteration adds the M-step on the client), and peak memory (resident set of the whole process
   tree, sampled every 50 ms with psutil: the command and its Dask workers).
   Targets: time per frame flat within 1.3× across sizes; memory flat beyond the chunk size; at 10⁶ frames
   ≤ 90 s cold, ≤ 45 s warm, ≤ 2 GB; `--workers 2` E-step ≥ 1.6× the in-process one. In-process runs the chunks
   in a thread per core (`--threads`, default the cores, at most 4); the largest size is also trained warm with `--threads 1`, the
   in-process E-step as it was when the target was set, and the workers' ratio is given against both.
3. A plot of the curve: docs/scale.png (README, "Large corpora").

Corpora live in $MRHMM_BENCH_DIR (default: the system temp folder), never in the repository; the 10,000-take corpus
is kept there and reused by later runs (its synth time is then the one recorded when it was made).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

#: Corpus sizes (frames) and the takes of the big corpus; override for a quick trial with MRHMM_BENCH_SIZES="1000,3000"
#: and MRHMM_BENCH_TAKES=40.
SIZES = tuple(int(x) for x in os.environ.get("MRHMM_BENCH_SIZES", "10000,100000,1000000").split(","))
TAKES = int(os.environ.get("MRHMM_BENCH_TAKES", "10000"))
ROOT = Path(__file__).resolve().parent.parent


def tree_rss(proc) -> int:
    """Resident bytes of a process and all its descendants."""
    import psutil

    total = 0
    try:
        procs = [proc] + proc.children(recursive=True)
    except psutil.Error:
        return 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total


def run_measured(cmd: list[str], env: dict | None = None) -> tuple[float, int, str]:
    """Wall seconds, peak tree RSS (bytes) and stdout of a command."""
    import psutil

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ps = psutil.Process(proc.pid)
    peak = [0]
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], tree_rss(ps))
            done.wait(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, err = proc.communicate()
    wall = time.perf_counter() - t0
    done.set()
    th.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {err[-2000:]}")
    return wall, peak[0], out


def make_corpus(work: Path) -> dict:
    big = work / "big"
    record = work / "synth.json"
    if (big / "takes.csv").is_file() and record.is_file():
        return json.loads(record.read_text())
    wall, peak, _ = run_measured([sys.executable, "-m", "mrhmm.cli", "synth", str(big), "--takes", str(TAKES), "--workers", "2"])
    info = {"takes": TAKES, "seconds": wall, "peak_bytes": peak, "load": os.getloadavg()[0], "when": time.strftime("%Y-%m-%d %H:%M")}
    record.write_text(json.dumps(info))
    return info


def subset(work: Path, frames: int) -> tuple[Path, int, int]:
    """The first takes of the big corpus making at least ``frames`` frames, as a corpus folder of hard links."""
    import csv

    big = work / "big"
    rows = list(csv.reader((big / "takes.csv").read_text().splitlines()))
    header, body = rows[0], rows[1:]
    from mrhmm.io.bvh import read_bvh_header

    keep, total = [], 0
    for r in body:
        keep.append(r)
        total += read_bvh_header(big / r[1]).n_frames
        if total >= frames:
            break
    if len(keep) == len(body):
        return big, len(keep), total
    folder = work / f"sub{frames}"
    if not (folder / "takes.csv").is_file():
        folder.mkdir(exist_ok=True)
        for r in keep:
            for rel in (r[1], r[2]):
                if not (folder / rel).exists():
                    os.link(big / rel, folder / rel)
        with open(folder / "takes.csv", "w", newline="") as fh:
            csv.writer(fh, lineterminator="\n").writerows([header] + keep)
    return folder, len(keep), total


HELPER = r"""
import json, resource, sys, time
import mrhmm.cli as cli
import mrhmm.model.train as train
stamps, passes = [], []
orig = cli._EmBar.__call__
def call(self, it, ll):
    stamps.append((self.desc, it, time.perf_counter()))
    orig(self, it, ll)
cli._EmBar.__call__ = call
run_em = train.run_em
def timed_run_em(one_pass, chain_states, where, n_frames, *args, **kw):  # every pass over the takes (the E-step:
    run = len({p[0] for p in passes})                                       # in-process or on the cluster), timed
    def timed(step, model, want_sq):
        t = time.perf_counter()
        out = one_pass(step, model, want_sq)
        passes.append((run, n_frames, step, time.perf_counter() - t))
        return out
    return run_em(timed, chain_states, where, n_frames, *args, **kw)
train.run_em = timed_run_em
t0 = time.perf_counter()
rc = cli.main(sys.argv[1:])
t1 = time.perf_counter()
print(json.dumps({"rc": rc, "seconds": t1 - t0, "stamps": stamps, "passes": passes,
                  "maxrss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))
"""


def train_once(corpus: Path, workers: int | None, cold: bool, out: Path, extra: tuple[str, ...] = ()) -> dict:
    import shutil

    if cold:
        shutil.rmtree(corpus / ".mrhmm", ignore_errors=True)
    cmd = [sys.executable, "-c", HELPER, "train", str(corpus), "-o", str(out), "--quiet", "--force", *extra]
    if workers:
        cmd += ["--workers", str(workers)]
    wall, peak, stdout = run_measured(cmd)
    info = json.loads(stdout.strip().splitlines()[-1])
    per_iter = []
    for desc in ("EM",):
        ts = [t for d, _, t in info["stamps"] if d == desc]
        per_iter += [b - a for a, b in itertools.pairwise(ts)]
    per_iter.sort()
    # the model's E-steps: the EM passes of the model's final fit — the last training on the whole corpus but one
    # (the plain-HMM baseline comes last; the search's fits come before, on the whole corpus only when it is small)
    whole = max((n for _, n, _, _ in info["passes"]), default=None)
    runs = sorted({r for r, n, _, _ in info["passes"] if n == whole})
    run = runs[-2] if len(runs) >= 2 else (runs[-1] if runs else None)
    e_steps = sorted(t for r, _, step, t in info["passes"] if r == run and step == "em")
    return {"wall": wall, "train_seconds": info["seconds"], "peak_bytes": peak, "main_maxrss": info["maxrss_bytes"],
            "em_iteration": per_iter[len(per_iter) // 2] if per_iter else None, "iterations": len(per_iter) + 1,
            "e_step": e_steps[len(e_steps) // 2] if e_steps else None}


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(13, 3.8))
    for mode, style in (("in-process", "-"), ("--workers 2", "--")):
        for phase, marker in (("cold", "o"), ("warm", "s")):
            rows = [r for r in results if r["mode"] == mode and r["phase"] == phase]
            x = [r["frames"] for r in rows]
            a.plot(x, [1e6 * r["train_seconds"] / r["frames"] for r in rows], style + marker, label=f"{mode}, {phase} store")
            b.plot(x, [r["peak_bytes"] / 2**30 for r in rows], style + marker, label=f"{mode}, {phase} store")
        rows = [r for r in results if r["mode"] == mode and r["phase"] == "warm" and r["e_step"]]
        c.plot([r["frames"] for r in rows], [1e6 * r["e_step"] / r["frames"] for r in rows], style + "^", label=mode)
    for ax, title in ((a, "train time per frame (µs)"), (b, "peak memory, process tree (GiB)"),
                      (c, "one E-step (pass over the takes) per frame (µs)")):
        ax.set_xscale("log")
        ax.set_xlabel("frames in the corpus")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    b.axhline(2.0, color="grey", lw=0.8, ls=":")
    a.legend(fontsize=7)
    c.legend(fontsize=7)
    fig.suptitle(f"mrhmm train (model + plain-HMM baseline), 2-core machine, load {os.getloadavg()[0]:.1f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def print_row(r: dict, label: str) -> None:
    """One training's line of the benchmark's running table."""
    em = f"{r['em_iteration']:9.3f}" if r["em_iteration"] else "        —"
    es = f"{r['e_step']:9.3f}" if r["e_step"] else "        —"
    print(f"{r['frames']:>9} {r['takes']:>6}  {label:<12} {r['phase']:<5} {r['wall']:7.1f} {r['train_seconds']:8.1f} "
          f"{1e6 * r['train_seconds'] / r['frames']:9.1f} {em} {es} {r['peak_bytes'] / 2**20:9.0f}  {r['load']:.1f}", flush=True)


def main() -> int:
    work = Path(os.environ.get("MRHMM_BENCH_DIR", Path(tempfile.gettempdir()) / "mrhmm-bench-scale"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"\nscale (corpora in {work}; load average {os.getloadavg()[0]:.2f} at the start)")
    syn = make_corpus(work)
    print(f"synth {syn['takes']} takes --workers 2: {syn['seconds']:.0f} s (target ≤ 300 s), peak {syn['peak_bytes'] / 2**20:.0f} MiB, "
          f"measured {syn['when']} at load {syn['load']:.1f}")
    results = []
    print(f"{'frames':>9} {'takes':>6}  {'mode':<12} {'store':<5} {'wall s':>7} {'train s':>8} {'µs/frame':>9} "
          f"{'EM iter s':>9} {'E-step s':>9} {'peak MiB':>9}  load")
    for size in SIZES:
        corpus, n_takes, frames = subset(work, size)
        for mode, workers in (("in-process", None), ("--workers 2", 2)):
            for phase in ("cold", "warm"):
                r = train_once(corpus, workers, phase == "cold", work / "model.npz")
                r.update(frames=frames, takes=n_takes, mode=mode, phase=phase, load=os.getloadavg()[0])
                results.append(r)
                print_row(r, mode)
    # the in-process E-step on one thread (--threads 1), as it ran before the chunks were threaded: what a cluster's
    # workers are measured against as well as the threaded default
    corpus, n_takes, frames = subset(work, SIZES[-1])
    one = train_once(corpus, None, False, work / "model.npz", ("--threads", "1"))
    one.update(frames=frames, takes=n_takes, mode="in-process, --threads 1", phase="warm", load=os.getloadavg()[0])
    print_row(one, "--threads 1")
    (work / "scale.json").write_text(json.dumps({"synth": syn, "train": results + [one]}, indent=1))
    big = [r for r in results if r["frames"] >= SIZES[-1]]

    def pick(mode, phase):
        return next(r for r in big if r["mode"] == mode and r["phase"] == phase)

    for phase in ("cold", "warm"):
        rows = [r for r in results if r["mode"] == "in-process" and r["phase"] == phase]
        per = [1e6 * r["train_seconds"] / r["frames"] for r in rows]
        # the cost of each further frame: the slope between consecutive sizes (what stays of the time per frame once
        # the fixed cost — the search of basis and ridges on at most 40 takes, start-up — is taken out)
        slopes = [1e6 * (b["train_seconds"] - a["train_seconds"]) / (b["frames"] - a["frames"]) for a, b in itertools.pairwise(rows)]
        fixed = rows[0]["train_seconds"] - slopes[0] * rows[0]["frames"] / 1e6 if slopes else float("nan")
        print(f"in-process, {phase} store: time per frame varies {max(per) / min(per):.2f}× across sizes (target ≤ 1.3×); "
              f"each further frame costs {' → '.join(f'{x:.1f}' for x in slopes)} µs between sizes "
              f"({max(slopes) / min(slopes) if slopes and min(slopes) > 0 else float('nan'):.2f}×), on a fixed {fixed:.1f} s")
    ratio = pick("in-process", "warm")["e_step"] / pick("--workers 2", "warm")["e_step"]
    ratio_one = one["e_step"] / pick("--workers 2", "warm")["e_step"]
    threaded = one["e_step"] / pick("in-process", "warm")["e_step"]
    print(f"10⁶ frames: cold {pick('in-process', 'cold')['wall']:.0f} s (≤ 90), warm {pick('in-process', 'warm')['wall']:.0f} s (≤ 45), "
          f"peak {max(r['peak_bytes'] for r in big if r['mode'] == 'in-process') / 2**30:.2f} GiB (≤ 2); "
          f"--workers 2 E-step {ratio_one:.2f}× the in-process one on one thread (≥ 1.6), {ratio:.2f}× the threaded default's "
          f"(which is {threaded:.2f}× one thread's)")
    print("\n| frames | takes | mode | feature store | wall (s) | µs/frame | one EM iteration (s) | its E-step (s) | peak memory (MiB) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results + [one]:
        em = f"{r['em_iteration']:.2f}" if r["em_iteration"] else "—"
        es = f"{r['e_step']:.2f}" if r["e_step"] else "—"
        print(f"| {r['frames']:,} | {r['takes']:,} | {r['mode']} | {r['phase']} | {r['wall']:.1f} | "
              f"{1e6 * r['wall'] / r['frames']:.0f} | {em} | {es} | {r['peak_bytes'] / 2**20:.0f} |")
    out = ROOT / "docs" / "scale.png"
    plot(results, out)
    print(f"plot: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
