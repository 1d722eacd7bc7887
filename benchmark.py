"""Reproduce the paper's experiments on this world: Table 1's rows over seeds and UAV counts, then
plots and a table.

Each run is one of the scripts, called with its normal command line, in a subprocess of its own:

    python benchmark.py                                # every row, seeds 1 2 3, on 3 UAVs
    python benchmark.py --results RESULTS.md           # the same, and RESULTS.md with its plots
    python benchmark.py --variants MADDPG Graph --num-agents 3 6 9
    python benchmark.py --num-agents 3 6 9 --seeds-at-scale 1   # seeds 1-3 on 3 UAVs, 1 at scale
    python benchmark.py --quick                        # a tiny sweep: the pipeline in two minutes
    python benchmark.py --print-commands | parallel -j 2  # GNU parallel, then --report-only
    python benchmark.py --print-sbatch > sweep.sbatch  # a Slurm array job, then --report-only
    python benchmark.py --re-evaluate --results RESULTS.md  # finished models evaluated again
    python benchmark.py --update-cost --num-agents 3 6 9    # an update round's cost, no training
    python benchmark.py --memory-probe                 # what a policy without memory can do
    python benchmark.py --planner-probe                # how fast each way of picking targets is
    python benchmark.py --lab --results RESULTS.md     # the lab sheet's runs: results/lab.json
    python benchmark.py --attention-picture            # whom each UAV listens to, a picture

At scale, MADDPG and R-MADDPG train on each N from scratch. A graph row trained from scratch on 6
or 9 UAVs never covered every target, so it takes the README's curriculum instead: its 3-UAV network
of the same seed trained on 6 UAVs, evaluated on 6 and 9; a sweep runs it once that 3-UAV run is
done, and --print-commands prints it only then. A run whose eval.json exists is skipped, so an
interrupted sweep resumes where it stopped (Ctrl-C stops the runs under way and starts no other);
a run that fails is reported with its log and the others go on. A run in progress in another sweep
on this machine is left to it. Plots and the table are made from whatever runs have finished.
The memory world's rows (the paper's two RNN claims where the targets are reported every 25 steps)
train on 3 UAVs only and get a small table of their own.

A run's folder, <output-dir>/runs/<row>__n<N>__s<seed>__<tag>, is named by a hash of the Args
it trains with, so a changed default, --quick's budget or another 3-UAV start makes a new folder,
and yesterday's stays as it was: no mode deletes, moves or writes over a file it did not write,
but --results' report and records, the table and plots, and the eval.json --re-evaluate renews.

This file is the command line; benchmarking/ holds the rest, a file per job (its __init__ lists
them).
"""

import argparse
import os
import signal
import sys
import tempfile

import env_wargame
from benchmarking import attention, cost, fail, lab, memory, planners, report, rows, sweep, tables
from training_run import write_text

MODES = {
    "--print-commands": "print one command line per run not finished yet and stop",
    "--print-sbatch": "print a Slurm array job, one task per run not finished yet, and stop",
    "--report-only": "run nothing: curves, table and report from the runs finished so far (or "
                     "elsewhere)",
    "--re-evaluate": "train nothing: evaluate each finished run's model.pt again with the scripts "
                     "as they are now (new eval.json fields), then curves, table and report",
    "--update-cost": "train nothing: time one update round and acting alone for each script at "
                     "each --num-agents, one after the other, and print the table",
    "--memory-probe": "train nothing: scripted policies without memory against the oracle where "
                      "the targets are reported every k steps (--target-report-every), and print "
                      "the table",
    "--planner-probe": "train nothing: the oracle's controller with the choice of targets made by "
                       "the optimal matching, a greedy central planner or a local rule, and print "
                       "the table",
    "--lab": "the lab sheet's short trainings (docs/lab.md), each exercise on seeds 1-5, then "
             "lab.json in --output-dir, or in the results/ folder beside --results (its report "
             "is not written)",
    "--attention-picture": "train nothing: one evaluation episode of the shipped 6-UAV network "
                           "with each UAV's attention weights a_ij (Eq. 2) on its comm-graph "
                           "edges: attention_episode.png in --output-dir, or in the results/ "
                           "folder beside --results"}
"""benchmark.py's modes besides the sweep, one at a time"""
PROBES = {"update_cost": {"num_agents"}, "memory_probe": set(), "planner_probe": set(),
          "lab": {"workers", "output_dir", "results"},
          "attention_picture": {"output_dir", "results"}}
"""the modes that run no row of the plan, and the flags each reads"""


def count(text):
    """An argparse type: a count of one or more."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return int(text)


def uav_count(text):
    """An argparse type: a number of UAVs the scripts take."""
    most = env_wargame.MAX_AGENTS
    if not text.isdigit() or not 1 <= int(text) <= most:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, {most}], got {text!r}")
    return int(text)


def seed(text):
    """An argparse type: a seed the scripts take."""
    if not text.isdigit() or int(text) >= 2**32:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**32), got {text!r}")
    return int(text)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = fail
    add = parser.add_argument
    add("--variants", nargs="+", default=list(rows.VARIANTS), choices=list(rows.VARIANTS),
        metavar="ROW", help=f"rows to run (Table 1, the memory world): {', '.join(rows.VARIANTS)}")
    add("--seeds", nargs="+", type=seed, default=[1, 2, 3])
    add("--num-agents", nargs="+", type=uav_count, default=[3],
        help="UAV counts to train on (a graph row at scale: the curriculum on 6, evaluated on 9)")
    add("--seeds-at-scale", type=count, metavar="K",
        help="train only the first K seeds on UAV counts other than 3 (default: every seed)")
    add("--workers", type=count, default=os.cpu_count(), help="runs side by side (one core each)")
    add("--output-dir", default="benchmark", help="runs, plots and the table go here")
    add("--quick", action="store_true", help="a tiny budget per run: the pipeline, not results")
    mode = parser.add_mutually_exclusive_group()  # a sweep, or one of these
    for flag, text in MODES.items():
        mode.add_argument(flag, action="store_true", help=text)
    add("--results", metavar="PATH", help="also write the report (RESULTS.md), its plots beside it")
    args = parser.parse_args(argv)
    for probe, reads in PROBES.items():
        unread = [f"--{name.replace('_', '-')}" for name, value in vars(args).items()
                  if name != probe and name not in reads and value != parser.get_default(name)]
        if getattr(args, probe) and unread:
            flags = ", ".join(f"--{name.replace('_', '-')}" for name in sorted(reads))
            fail(f"--{probe.replace('_', '-')} reads no run of the plan and none of "
                 f"{', '.join(unread)}: "
                 "give it alone" + f" or with {flags}" * bool(reads))
    for name in ("variants", "seeds", "num_agents"):
        given = getattr(args, name)
        repeated = sorted({str(v) for v in given if given.count(v) > 1})
        if repeated:
            fail(f"--{name.replace('_', '-')} names {', '.join(repeated)} more than once: each "
                 "run of the plan is one row, seed and UAV count")
    writable_folder(args.output_dir)
    if args.results:
        writable_file(args.results)
    return args


def writable_folder(path):
    """--output-dir names a folder, or one this process can make (a scratch folder can be made in
    the nearest folder above it that exists), whose runs/ and lab/ are folders or not there yet, or
    the sweep stops here with one sentence."""
    if not path:
        fail("--output-dir is empty: give a folder for the runs, e.g. benchmark")
    if os.path.islink(path) and not os.path.exists(path):
        fail(f"--output-dir {path} is a link to {os.readlink(path)}, which does not exist")
    if os.path.exists(path) and not os.path.isdir(path):
        fail(f"--output-dir {path} is a file, not a folder for the runs")
    above = os.path.abspath(path)
    while not os.path.exists(above):
        above = os.path.dirname(above)
    if not os.path.isdir(above):
        fail(f"--output-dir {path} cannot be made: {above} is a file")
    if not os.access(above, os.W_OK | os.X_OK):
        fail(f"--output-dir {path} cannot be written: permission denied in {above}")
    try:  # a folder that can be made here (os.access says yes for root, even in /proc)
        tempfile.TemporaryDirectory(dir=above).cleanup()
    except OSError as error:
        fail(f"--output-dir {path} cannot be made in {above}: {error.strerror or error}")
    for inside in ("runs", "lab"):  # the folders the runs go in
        where = os.path.join(path, inside)
        if os.path.islink(where) and not os.path.exists(where):
            fail(f"--output-dir {path} holds {where}, a link to {os.readlink(where)}, which does "
                 "not exist, where its runs go: move it away or give another --output-dir")
        if os.path.exists(where) and not os.path.isdir(where):
            fail(f"--output-dir {path} holds a file {where} where its runs go: move it away or "
                 "give another --output-dir")


def writable_file(path):
    """--results names a text file this process can write, in a folder that exists (checked by
    writing a scratch file beside it) beside a results/ folder for its plots and records, or the
    sweep stops here with one sentence."""
    if os.path.isdir(path):
        fail(f"--results {path} is a folder: give the report's file name, e.g. RESULTS.md")
    folder = os.path.dirname(os.path.abspath(path))
    try:
        with tempfile.NamedTemporaryFile(dir=folder):
            pass
    except OSError as error:
        fail(f"--results {path} cannot be written: {error.strerror or error}")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        fail(f"--results {path} cannot be written: permission denied")
    beside = os.path.join(folder, "results")
    if os.path.exists(beside) and not os.path.isdir(beside):
        fail(f"--results {path} cannot be written: its plots and records go in {beside}, which "
             "is a file")
    if os.path.exists(path):  # its hand-written Reading is kept, so it is read first
        try:
            with open(path, encoding="utf-8") as f:
                f.read()
        except (OSError, UnicodeDecodeError) as error:
            fail(f"--results {path} cannot be read as text ({error.__class__.__name__}): its "
                 "Reading would be kept from it; move it away or name another file")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    plan = rows.plan(args.variants, args.seeds, args.num_agents, args.seeds_at_scale)
    if args.update_cost:
        print(cost.cost_table(args))
        return 0
    if args.memory_probe:
        print(memory.probe_table())
        return 0
    if args.planner_probe:
        print(planners.planner_table())
        return 0
    # the lab's records and the picture go where the sweep's do: beside --results, or in
    # --output-dir
    folder = os.path.join(os.path.dirname(os.path.abspath(args.results)), "results") if (
        args.results) else args.output_dir
    if args.lab:
        return lab.lab(args.output_dir, args.workers, os.path.join(folder, lab.RECORDS))
    if args.attention_picture:
        print(f"written: {attention.draw(os.path.join(folder, attention.PICTURE))}")
        return 0
    if args.results:  # recorded runs count as finished, here as on the machine that ran them
        sweep.restore_records(args, plan)
    if args.print_sbatch or args.print_commands:
        sweep.print_commands(args, plan, argv)
        return 0
    if args.report_only and not os.path.isdir(args.output_dir):
        hint = (f"and the records beside --results {args.results} hold no run of this plan"
                if args.results else "(give --results to restore the recorded runs there)")
        fail(f"--report-only reports the runs in --output-dir {args.output_dir}, which does not "
             f"exist {hint}")
    if args.report_only:
        failed = []
    elif args.re_evaluate:
        with_model = [p for p in plan if rows.model_of(rows.run_folder(args, *p))]
        failed = sweep.in_parallel(args, sweep.re_evaluate, with_model, "re-evaluate")
    else:
        failed = sweep.sweep(args, plan)
    if sweep.stopped:
        print(f"benchmark.py: stopped by {signal.Signals(sweep.stopped[0]).name}: the runs under "
              "way saved their model.pt and stopped, no other run started; the same command goes "
              "on from there", file=sys.stderr)
        return 130
    os.makedirs(args.output_dir, exist_ok=True)
    for name, variants in report.FIGURES.items():
        report.plot_curves(args, args.seeds, os.path.join(args.output_dir, name),
                           [v for v in variants if v in args.variants])
    text = tables.table(args, [v for v in args.variants if v in rows.TABLE_1], args.seeds)
    memory_text = tables.memory_table(args, args.seeds)
    write_text(os.path.join(args.output_dir, "table.md"), text + "\n\n" + memory_text + "\n")
    print(text + "\n\n" + memory_text)
    print(f"table and curves written to {args.output_dir}")
    if args.results:
        report.write_results(args, plan, text, memory_text, argv)
        sweep.save_records(args, plan)
        sweep.save_networks(args, plan)
        print(f"report written to {args.results}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
