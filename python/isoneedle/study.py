"""Studies on a Dask cluster: ``python3 -m isoneedle.study SCENARIO... [--scheduler tcp://HOST:8786]``.

The same study as ``isoneedle study`` (scenarios x methods x trials, trial k shifting every
respiration phase by 2*pi*k/trials; the paper's experiments), with the trials spread over the
workers of a Dask cluster: a local cluster sized to the machine by default, or the running
scheduler given by --scheduler (or --scheduler-file), whose workers have this package installed (docs/studies.md).

Each Dask task runs one trial in its worker process through the C++ study's own trial function
(``run_study_trial``) into a temporary folder, and returns the trial's per-step series and its two
files. The client writes runs/<scenario>/<method>/trial_<k>/{steps.csv, summary.json} under --out
as each result arrives, then aggregates with the C++ study's aggregation (``aggregate_study``): the
per-method CSVs, summary.json and the figures are those ``isoneedle study`` writes for the same
trials. A trial that fails is retried once (Dask's retries), then reported with its scenario,
method and trial index and listed in summary.json's "failed_trials"; the study goes on. The tasks
of a worker lost mid-study are re-run by the scheduler on the others; each trial is written and
aggregated exactly once.

Exit status: 0 when every trial succeeded, 1 when some failed (the summary says which) or the
study could not finish, 2 for bad options or input (a message names the option or file), 130 when
interrupted (no summary written).
"""
import argparse
import json
import os
import re
import sys
import tempfile
import time
import uuid

EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 1, 2, 130


class TrialFailed(Exception):
    """A trial whose run failed on its worker (message: scenario, method, trial and the error)."""


class _InputProblem(Exception):
    """Bad options or input found by the client: exit status 2."""


def _positive_seconds(text):
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError("expected a finite time > 0 s, got %s" % text)
    return value


def parse_arguments(argv=None):
    """The options of ``isoneedle study`` (same names and defaults) and those of the cluster."""
    p = argparse.ArgumentParser(
        prog="python3 -m isoneedle.study",
        description="Trials x methods x scenarios on a Dask cluster, aggregated as by `isoneedle study` "
        "(the paper's experiments; docs/studies.md).")
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="Scenario files")
    p.add_argument("--methods", default="iso,virtual", help="Comma-separated: iso,virtual,linearized,reprojection,none")
    p.add_argument("--trials", type=int, default=1, help="Trials per scenario and method (respiration phase 2*pi*k/trials)")
    p.add_argument("--duration", type=_positive_seconds, default=-1.0,
                   help="Simulated time in s, finite and > 0 (default: each scenario's)")
    p.add_argument("--jobs", type=int, default=0,
                   help="Worker processes of the local cluster, >= 1, or 0 for the number of cores (not with --scheduler)")
    p.add_argument("--backend", default="cpu", help="Compliance backend: cpu|vulkan|auto|checked")
    p.add_argument("--out", default="out/study", help="Output folder")
    p.add_argument("--factor-update", default=None, help="sync|async|ahead for every run (default: each scenario's)")
    p.add_argument("--no-plots", action="store_true", help="Do not call the plotting script")
    p.add_argument("--no-priority", action="store_true",
                   help="One weighted least squares over all objectives (the paper's controller) in every run")
    p.add_argument("--end-steps", type=int, default=25, help="Steps at the end of each run for the end-of-insertion timing")
    p.add_argument("--sweep", default=None, metavar="FIELD=v1,v2,...",
                   help="every scenario once per value of that field (as isoneedle study --sweep)")
    p.add_argument("--alignment-mm", type=float, default=1.0,
                   help="Data collection starts when the tip is this close to the target (mm)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="Address of a running Dask scheduler (default: a local cluster on this machine)")
    p.add_argument("--scheduler-file", default=None, metavar="FILE",
                   help="The scheduler's address from the file `dask-scheduler --scheduler-file FILE` wrote (e.g. on Slurm)")
    p.add_argument("--connect-timeout", type=_positive_seconds, default=30.0,
                   help="s to wait for the scheduler and its first worker (default 30)")
    p.add_argument("--retries", type=int, default=1, help="Reruns of a failed trial before it is marked failed (default 1)")
    args = p.parse_args(argv)
    if args.jobs < 0:
        p.error("--jobs: expected a number of worker processes >= 1, or 0 for one per core, got %d" % args.jobs)
    if args.retries < 0:
        p.error("--retries: expected 0 or more, got %d" % args.retries)
    if args.scheduler is not None and args.scheduler_file is not None:
        p.error("--scheduler and --scheduler-file: give one of them")
    if args.scheduler_file is not None:
        if args.jobs:
            p.error("--jobs sizes the local cluster: leave it out with --scheduler-file (the workers there set their own)")
        if not os.path.isfile(args.scheduler_file):
            p.error("--scheduler-file: no such file: %s" % args.scheduler_file)
        address = _scheduler_file_address(args.scheduler_file)
        if isinstance(address, str) and address.startswith("error: "):
            p.error("--scheduler-file %s: %s" % (args.scheduler_file, address[len("error: "):]))
    if args.scheduler is not None:
        if args.jobs:
            p.error("--jobs sizes the local cluster: leave it out with --scheduler (the workers there set their own)")
        if not re.fullmatch(r"(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+", args.scheduler):
            p.error("--scheduler: expected an address such as tcp://HOST:8786, got %r" % args.scheduler)
    return args


def _scheduler_file_address(path):
    """The scheduler address in the JSON file `dask-scheduler --scheduler-file` writes, or
    "error: ..." saying what the file holds instead (read at most 1 MiB)."""
    try:
        with open(path, "rb") as f:
            text = f.read(1 << 20)
        info = json.loads(text.decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return "error: expected the JSON that dask-scheduler writes (%s)" % _error_text(e)
    if not isinstance(info, dict) or not isinstance(info.get("address"), str):
        return "error: expected a JSON object with an \"address\" string, as dask-scheduler writes"
    if not re.fullmatch(r"(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+", info["address"]):
        return "error: its address %r is not a scheduler address such as tcp://HOST:8786" % info["address"][:100]
    return info["address"]


def study_options(args):
    """The dict of StudyOptions that the C++ study functions take (python/bindings.cpp)."""
    return {
        "scenarios": list(args.scenarios),
        "methods": [m for m in args.methods.split(",")],
        "trials": args.trials,
        "duration": args.duration,
        "backend": args.backend,
        "factor_update": args.factor_update,
        "no_priority": args.no_priority,
        "out_dir": args.out,
        "plots": not args.no_plots,
        "end_steps": args.end_steps,
        "alignment_mm": args.alignment_mm,
        "sweep": args.sweep,
    }


def run_trial(options, scenario, scenario_name, method, trial, runs_per_host):
    """One trial on a Dask worker: run into a temporary folder, return the result with its files.

    runs_per_host: Dask threads per worker host when the study started; the runs sharing this
    host's cores (a new worker's own thread count when its host is not listed)."""
    import isoneedle
    from distributed import get_worker
    from distributed.comm import get_address_host

    worker = get_worker()
    state = getattr(worker, "state", None)  # Worker.state.nthreads since distributed 2022.8
    threads = state.nthreads if state is not None and hasattr(state, "nthreads") else worker.nthreads
    parallel_runs = max(1, int(runs_per_host.get(get_address_host(worker.address), threads)))
    # In the worker's own folder (Dask removes it, and those of killed workers, itself).
    with tempfile.TemporaryDirectory(prefix="isoneedle-trial-", dir=getattr(worker, "local_directory", None)) as root:
        result = isoneedle.run_study_trial(options, scenario, method, trial, root, parallel_runs)
        if result["error"]:
            raise TrialFailed("scenario %s, method %s, trial %d: %s" % (scenario_name, method, trial, result["error"]))
        folder = isoneedle.study_trial_folder(root, scenario_name, method, trial)
        files = {}
        for name in ("steps.csv", "summary.json"):
            with open(os.path.join(folder, name), "rb") as f:
                files[name] = f.read()
    result["files"] = files
    result["worker"] = worker.address
    result["version"] = isoneedle.__version__
    return result


def write_trial_folder(out_dir, scenario_name, result):
    """runs/<scenario>/<method>/trial_<k>/ under out_dir, as run_insertion writes it: a stale
    summary.json removed first, steps.csv, then summary.json atomically (it marks a complete run)."""
    import isoneedle

    folder = isoneedle.study_trial_folder(out_dir, scenario_name, result["method"], result["trial"])
    os.makedirs(folder, exist_ok=True)
    summary = os.path.join(folder, "summary.json")
    if os.path.exists(summary):
        os.remove(summary)
    with open(os.path.join(folder, "steps.csv"), "wb") as f:
        f.write(result["files"]["steps.csv"])
    with open(summary + ".tmp", "wb") as f:
        f.write(result["files"]["summary.json"])
        f.flush()
        os.fsync(f.fileno())
    os.replace(summary + ".tmp", summary)
    return folder


def _runs_per_host(client):
    """Dask threads per worker host (the runs that share a host's cores)."""
    from distributed.comm import get_address_host

    hosts = {}
    for address, info in client.scheduler_info()["workers"].items():
        host = info.get("host") or get_address_host(address)
        hosts[host] = hosts.get(host, 0) + int(info.get("nthreads", 1))
    return hosts


def _error_text(exception):
    text = str(exception) or type(exception).__name__
    return text if isinstance(exception, TrialFailed) else "%s: %s" % (type(exception).__name__, text)


def run_distributed_study(client, args, options, names, cluster_description):
    """Submits every trial, writes each trial's folder as its result arrives (progress bar with
    ETA), aggregates with the C++ study's code; returns (StudySummary, failures)."""
    import isoneedle
    from distributed import as_completed
    from tqdm import tqdm

    worker_options = dict(options, scenarios=[os.path.abspath(f) for f in options["scenarios"]])
    runs_per_host = _runs_per_host(client)
    token = uuid.uuid4().hex[:12]  # keys unique to this study on a shared scheduler
    trials = {}
    for s, name in enumerate(names):
        for method in options["methods"]:
            for k in range(options["trials"]):
                future = client.submit(run_trial, worker_options, s, name, method, k, runs_per_host,
                                       key="isoneedle-trial-%s-%d-%s-%d" % (token, s, method, k),
                                       retries=args.retries, pure=False)
                trials[future] = (s, method, k)
    results, failures, mismatched = {}, {}, set()
    with tqdm(total=len(trials), unit="trial", desc="study", file=sys.stderr, mininterval=0.5, dynamic_ncols=True) as bar:
        for future in as_completed(list(trials)):
            s, method, k = trials[future]
            if (s, method, k) in results or (s, method, k) in failures:
                continue  # each trial counts once
            if future.status == "finished":
                result = future.result()
                if result.get("version") != isoneedle.__version__ and result.get("worker") not in mismatched:
                    mismatched.add(result.get("worker"))
                    bar.write("isoneedle.study: warning: worker %s runs isoneedle %s, this client %s" % (
                        result.get("worker"), result.get("version"), isoneedle.__version__), file=sys.stderr)
                write_trial_folder(options["out_dir"], names[s], result)
                del result["files"]  # written; the aggregation needs the series only
                results[(s, method, k)] = result
            else:
                try:
                    error = _error_text(future.exception())
                except Exception as e:  # cancelled: no exception to fetch
                    error = "%s (%s)" % (future.status, _error_text(e))
                failures[(s, method, k)] = {"scenario": s, "method": method, "trial": k, "error": error}
                message = error if error.startswith("scenario ") else \
                    "scenario %s, method %s, trial %d: %s" % (names[s], method, k, error)
                bar.write("isoneedle.study: trial failed after %d %s: %s" % (
                    args.retries + 1, "try" if args.retries == 0 else "tries", message), file=sys.stderr)
            future.release()
            bar.set_postfix(failed=len(failures), refresh=False)
            bar.update(1)
    trial_list = [results[key] if key in results else failures[key] for key in sorted(set(results) | set(failures))]
    summary = isoneedle.aggregate_study(options, trial_list, cluster_description["threads"], {"cluster": cluster_description})
    return summary, failures


def _cluster_description(client, scheduler):
    workers = client.scheduler_info()["workers"]
    return {"scheduler": scheduler or "local", "workers": len(workers),
            "threads": sum(int(w.get("nthreads", 1)) for w in workers.values()),
            "hosts": sorted({w.get("host", "") for w in workers.values()})}


def _print_results(summary, out_dir):
    # The lines of `isoneedle study`, from the StudySummary.
    for sc in summary.scenarios:
        for m in sc.methods:
            end = m.step_ms_end_p50
            print("%-20s %-13s final distance %.3f mm, mean in window %.3f mm, final angle %.4f rad, "
                  "final stress %.1f Pa, end step MM/Inv/FE %.2f/%.3f/%.3f ms" % (
                      sc.name, m.method, m.final_distance_mm.mean, m.window_mean_distance_mm.mean,
                      m.final_angle_rad.mean, m.final_mean_von_mises_Pa.mean, end.MM, end.Inv, end.FE))
    print("results and figures written to %s" % out_dir)


def _prepare(args):
    """Checks the options and scenarios as `isoneedle study` does, before any cluster starts;
    creates --out and removes a stale summary.json. Returns (options, scenario names)."""
    import isoneedle

    options = study_options(args)
    names = isoneedle.load_study(options)
    try:
        os.makedirs(args.out, exist_ok=True)
        stale = os.path.join(args.out, "summary.json")
        if os.path.exists(stale):
            os.remove(stale)  # summary.json appears only when this study has finished
    except OSError as e:
        raise _InputProblem("%s: cannot create the output folder or remove its old summary.json: %s" % (args.out, e))
    return options, names


def main(argv=None):
    args = parse_arguments(argv)
    import isoneedle

    try:
        options, names = _prepare(args)
    except (isoneedle.InputError, _InputProblem) as e:
        print("isoneedle.study: error: %s" % e, file=sys.stderr)
        return EXIT_INPUT

    import logging
    from distributed import Client, LocalCluster

    cluster = client = None
    try:
        try:
            if args.scheduler is None and args.scheduler_file is None:
                trial_count = len(names) * len(options["methods"]) * options["trials"]
                workers = min(args.jobs or os.cpu_count() or 1, trial_count)
                # One thread per worker process: trials run side by side, each with its share of
                # the cores (run_study_trial's parallel_runs). Listening on 127.0.0.1 only (a
                # scheduler runs what clients send: docs/studies.md); no dashboard (it needs bokeh).
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=logging.ERROR)
                client = Client(cluster)
            elif args.scheduler is not None:
                client = Client(args.scheduler, timeout=args.connect_timeout)
            else:
                client = Client(scheduler_file=args.scheduler_file, timeout=args.connect_timeout)
            client.wait_for_workers(1, timeout=args.connect_timeout)
        except (OSError, TimeoutError, ValueError, KeyError) as e:
            where = "--scheduler %s" % args.scheduler if args.scheduler else \
                "--scheduler-file %s" % args.scheduler_file if args.scheduler_file else "the local cluster"
            print("isoneedle.study: error: %s: no scheduler with a worker reached within %g s (%s)" % (
                where, args.connect_timeout, _error_text(e)), file=sys.stderr)
            return EXIT_INPUT
        started = time.monotonic()
        description = _cluster_description(client, args.scheduler or (client.scheduler.address if args.scheduler_file else None))
        try:
            summary, failures = run_distributed_study(client, args, options, names, description)
        except (isoneedle.InputError, OSError) as e:  # e.g. an output it could not write, as `isoneedle study`
            print("isoneedle.study: error: %s" % e, file=sys.stderr)
            return EXIT_INPUT
        except isoneedle.Error as e:
            print("isoneedle.study: %s" % e, file=sys.stderr)
            return EXIT_FAILED
        _print_results(summary, args.out)
        total = len(names) * len(options["methods"]) * options["trials"]
        print("%d trials on %d workers (%d threads) in %.1f s" % (
            total, description["workers"], description["threads"], time.monotonic() - started), file=sys.stderr)
        if failures:
            print("isoneedle.study: %d of %d trials failed; they are listed in %s (failed_trials)" % (
                len(failures), total, os.path.join(args.out, "summary.json")), file=sys.stderr)
            return EXIT_FAILED
        return 0
    except KeyboardInterrupt:
        print("\nisoneedle.study: interrupted; no summary written, the trials done are in %s" % os.path.join(
            args.out, "runs"), file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


if __name__ == "__main__":
    # Run as the importable module isoneedle.study, not as __main__: the tasks the workers receive
    # refer to isoneedle.study.run_trial, which a worker can import.
    from isoneedle import study as _study

    sys.exit(_study.main())
