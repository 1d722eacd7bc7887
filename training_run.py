"""The plumbing the four scripts share, so that each of them reads as its algorithm: the command
line (Args from flags and a checkpoint), --eval-only and --init-from, the replay buffer's memory
check, a run's folder and what it writes there, and how a run stops.

A run folder `<output_dir>/<exp_name>__<seed>__<time>` receives args.json, progress.csv (a row per
batch of episodes, with a progress bar beside it), learning_curve.png, model.pt, eval.json and the
evaluation's pictures. Ctrl-C and SIGTERM are only noted, and training (or evaluation) stops at
the next step; the model is saved before the signals get their usual meaning back. No algorithm
lives here: the networks, the buffer's fields, the noise and the updates are in each script, the
rules and the score in env_wargame.py.
"""

import argparse
import ast
import csv
import dataclasses
import errno
import json
import math
import os
import re
import shlex
import signal
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

import env_wargame

PROGRESS_COLUMNS = ["episode", "global_step", "team_return", "collisions", "detections", "success",
                    "critic_loss", "actor_loss", "sps", "wall_time"]
"""progress.csv's columns; return_agent_<i> of each UAV follow team_return"""
RUN_FIELDS = ("exp_name", "output_dir", "eval_only", "checkpoint", "init_from")
"""the Args that say what a command does and where it writes, not what was trained: a checkpoint's
values of these are never taken"""
WORLD_BEFORE_ITS_OPTIONS = {name: before for name, (_, before) in env_wargame.OPTIONS.items()}
"""the world's Args, at the values a checkpoint written before these fields existed trained with"""
LIMITS = {"hidden_dim": 512, "heads": 64, "graph_taps": 16, "num_agents": env_wargame.MAX_AGENTS,
          "max_steps": env_wargame.MAX_STEPS, "eval_max_steps": env_wargame.MAX_STEPS,
          "threads": 4 * (os.cpu_count() or 1), **env_wargame.OPTION_LIMITS}
"""the largest value of each of these Args: at the limits every script's networks with their
targets and Adam's moments still fit in a few GiB (tests/test_scripts.py builds them), an episode
ends, and torch gets no more threads than a few per core (far more crashed it)"""
NOT_COMPUTED = torch.tensor(float("nan"))
"""a loss before this run computed it (a resumed run's actor loss until its first actor step):
progress.csv shows nan, and the divergence check reads only the losses the run computed"""


def interrupted_quietly(kind, value, traceback):
    """sys.excepthook: Ctrl-C before a run notes its signals (reading a checkpoint, building the
    world, where nothing is written yet) ends in one line and exit status 130, as a stop later
    does; other errors as usual."""
    if not issubclass(kind, KeyboardInterrupt):
        return sys.__excepthook__(kind, value, traceback)
    print(f"{os.path.basename(sys.argv[0])}: stopped by Ctrl-C", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)  # an excepthook cannot choose the exit status


sys.excepthook = interrupted_quietly


# ---------------------------------------------------------------------- the command line
def refuse(variant, message):
    """Bad input ends a script with one sentence and exit status 2, never a traceback."""
    print(f"{variant}.py: error: {message}", file=sys.stderr)
    sys.exit(2)


def requirement(name, kind, value):
    """What an Args field of the scripts must hold, or None when `value` does (`not ... >=` also
    catches NaN): the command line's rules, the same for every script and for the values a
    checkpoint brings."""
    if kind is bool:
        return None if type(value) is bool else "true or false"
    if kind is str and name == "exp_name":  # the name of a folder inside --output-dir
        plain = type(value) is str and re.fullmatch(r"[\w.-]{1,200}", value) and value.strip(".")
        return None if plain else "a plain folder name (at most 200 letters, digits, '_', '-', '.')"
    if kind is str and name == "reward":
        return None if value in env_wargame.REWARDS else f"one of {', '.join(env_wargame.REWARDS)}"
    if kind is str:
        return None if type(value) is str else "a string"
    if kind == tuple[int, ...]:  # UAV counts
        most = LIMITS["num_agents"]
        plain = type(value) is tuple and all(type(n) is int and 1 <= n <= most for n in value)
        return None if plain else f"integers in [1, {most}]"
    if kind is int and name == "seed":  # what numpy and torch both take
        return None if type(value) is int and 0 <= value < 2**32 else "an integer in [0, 2**32)"
    if kind is int and name in ("num_envs", "eval_episodes"):  # copies of the world in one space
        most = env_wargame.MAX_COPIES
        return None if type(value) is int and 1 <= value <= most else f"an integer in [1, {most}]"
    if kind is int and name in LIMITS:
        most = LIMITS[name]
        return None if type(value) is int and 1 <= value <= most else f"an integer in [1, {most}]"
    if kind is int:
        return None if type(value) is int and value >= 1 else "a positive integer"
    if not (type(value) in (int, float) and math.isfinite(value) and value >= 0):
        return "a finite non-negative number"
    if name == "max_grad_norm" and value == 0:  # a clip at 0 scales every gradient to 0
        return "a finite positive number"
    if name in ("tau", "noise_decay_fraction") and not 0 < value <= 1:  # they divide or mix
        return "in (0, 1]"
    return "in [0, 1]" if name == "gamma" and value > 1 else None


def read_script(path):
    """A script's docstring and the docstring under each field of its Args: the flags' help."""
    with open(path) as f:
        tree = ast.parse(f.read())
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args").body
    return ast.get_docstring(tree), {
        field.target.id: doc.value.value for field, doc in zip(body, body[1:])
        if isinstance(field, ast.AnnAssign) and isinstance(doc, ast.Expr)}


def parse_args(script, Args, size_agnostic, network_args, argv=None):
    """Args of the script at path `script` from the command line: a --kebab-case flag per field
    (booleans: --flag / --no-flag), its docstring the help. With --eval-only or --init-from, the
    checkpoint's values of the fields that describe the training are the defaults (a flag typed
    wins), except `network_args`, which built its networks: those a flag may not change. Bad input
    ends in one sentence."""
    variant = os.path.splitext(os.path.basename(script))[0]

    def fail(message):
        refuse(variant, message)

    description, docs = read_script(script)
    parser = argparse.ArgumentParser(description=description, argument_default=argparse.SUPPRESS)
    parser.error = fail
    fields = {f.name: f for f in dataclasses.fields(Args)}
    for name, field in fields.items():
        kind = {bool: {"action": argparse.BooleanOptionalAction},
                tuple[int, ...]: {"type": int, "nargs": "*"}}.get(field.type, {"type": field.type})
        parser.add_argument(flag(name), **kind,
                            help=f"{docs[name]} (default: {field.default})".replace("%", "%%"))
    given = vars(parser.parse_args(argv))
    given = {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}
    if given.get("eval_only") and not given.get("checkpoint"):
        fail("--eval-only needs --checkpoint PATH")
    if given.get("checkpoint") and not given.get("eval_only"):
        fail("--checkpoint is read by --eval-only only (to train on from a model.pt: --init-from)")
    if given.get("eval_only") and given.get("init_from"):
        fail("--eval-only trains nothing, so it takes no --init-from")
    path = given.get("checkpoint") or given.get("init_from")
    saved = load_checkpoint(path, variant)["args"] if path else {}
    saved = {k: v for k, v in saved.items() if k in fields and k not in RUN_FIELDS}
    for name in network_args:
        if name in given and name in saved and given[name] != saved[name]:
            fail(f"{flag(name)} {given[name]} differs from the {saved[name]} that the networks in "
                 f"{path} were built with")
    args = Args(**(saved | given))
    for name, field in fields.items():  # a checkpoint's values too: its file may hold anything
        need = requirement(name, field.type, getattr(args, name))
        if need:
            whence = f" (the value in {path})" if name in saved and name not in given else ""
            fail(f"{flag(name)} must be {need}, got {getattr(args, name)!r}{whence}")
    if saved and not size_agnostic and args.num_agents != saved["num_agents"]:
        fail(f"the checkpoint was trained with {saved['num_agents']} UAVs and {variant}.py acts "
             f"for that many only (graph_maddpg.py can act for any number)")
    if args.eval_num_agents and not size_agnostic:
        fail(f"{variant}.py cannot evaluate on other UAV counts: --num-agents sets its input size")
    if not args.batch_size <= args.learning_starts <= args.buffer_size:
        fail(f"--batch-size {args.batch_size}, --learning-starts {args.learning_starts} and "
             f"--buffer-size {args.buffer_size} must be in that order, or no update could run")
    return args


def flag(name):
    return "--" + name.replace("_", "-")


def world_options(args):
    """The world's options that a script's Args set, as WargameEnv's keywords (env_wargame.OPTIONS):
    the training world and the evaluation's are the same world."""
    return {keyword: getattr(args, name) for name, (keyword, _) in env_wargame.OPTIONS.items()
            if hasattr(args, name)}


# ---------------------------------------------------------------------- checkpoints
def load_checkpoint(path, variant, modules=None, args=None):
    """A model.pt of this variant's script: its args, and the state dicts loaded into `modules`
    (networks, optimizers) when given; `args`, the command's, name what differs when a network
    does not fit. Anything else ends the script with one sentence."""
    if os.path.isdir(path):
        refuse(variant, f"checkpoint {path} is a folder: give the model.pt in it")
    try:
        os.stat(path)
    except OSError as error:
        if error.errno == errno.ELOOP:
            refuse(variant, f"checkpoint {path} is a link in a loop")
    if os.path.islink(path) and not os.path.exists(path):
        refuse(variant, f"checkpoint {path} is a link to {os.readlink(path)}, which does not exist")
    if not os.path.isfile(path):
        left = " (only the .tmp that a save killed midway leaves, which holds no model)" * (
            os.path.isfile(path + ".tmp"))
        refuse(variant, f"checkpoint {path} does not exist{left}")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)  # no code in it runs
    except Exception as error:  # a truncated, foreign or code-carrying file: say so in one line
        refuse(variant, f"cannot read checkpoint {path}: {error.__class__.__name__}")
    done = saved.get("trained_for") if isinstance(saved, dict) else None  # episodes, steps, rounds
    if not (isinstance(saved, dict) and isinstance(saved.get("args"), dict)
            and "num_agents" in saved["args"] and "variant" in saved
            and isinstance(done, (list, tuple)) and len(done) == 3
            and all(type(n) is int and n >= 0 for n in done)
            and isinstance(saved["variant"], str)
            and isinstance(saved["args"].get("init_from", ""), str)):  # eval.json repeats it
        refuse(variant, f"{path} is not a checkpoint written by these scripts")
    saved["args"] = WORLD_BEFORE_ITS_OPTIONS | saved["args"]  # an older checkpoint: its world
    if saved["variant"] != variant:
        refuse(variant, f"{path} was trained by {saved['variant']}.py, not {variant}.py: use "
                        "that script")
    missing = [name for name in modules or {} if name not in saved]
    if missing and "actor" in saved:
        refuse(variant, f"{path} holds the actor alone, not its {', '.join(missing)} (a trained "
                        "network, as results/networks/ keeps them): --init-from needs the model.pt "
                        "of a training run; --eval-only --checkpoint evaluates this one")
    for name, module in (modules or {}).items():
        problem = tensors_problem(saved.get(name))
        if problem:
            refuse(variant, f"{path} holds {problem} in its {name}, not weights these scripts "
                            "write")
        try:
            if isinstance(module, torch.optim.Optimizer):
                module.load_state_dict(moments(module, saved[name]))
            else:
                module.load_state_dict(saved[name])
            fits = not isinstance(module, torch.optim.Optimizer) or moments_fit(module)
        except (KeyError, RuntimeError, ValueError, TypeError, AttributeError, IndexError):
            fits = False
        if not fits:
            apart = [f"{flag(k)} {getattr(args, k)!r} against its {saved['args'][k]!r}"
                     for k in saved["args"] if hasattr(args, k) and k not in RUN_FIELDS
                     and not k.startswith("eval_") and k not in ("seed", "num_agents")
                     and getattr(args, k) != saved["args"][k]]
            because = f" ({', '.join(apart)})" if apart else ""
            refuse(variant, f"the {name} in {path} does not fit what these arguments build"
                            f"{because}")
    return saved


ADAM_MOMENTS = {"step", "exp_avg", "exp_avg_sq"}
"""what a checkpoint gives an Adam of each parameter; its settings (lr, betas, eps, ...) are the
script's own, as a checkpoint's could make the first step fail or train the wrong way"""


def moments(optimizer, saved):
    """A state dict for `optimizer`: its own param_groups, and each parameter's Adam moments and
    step count from the saved one, matched to the parameters as torch matches them (by position
    in the groups). Raises ValueError when they are not moments and a count of these groups."""
    own = optimizer.state_dict()["param_groups"]
    groups, state = saved["param_groups"], saved["state"]
    if not (isinstance(groups, list) and len(groups) == len(own) and isinstance(state, dict)
            and all(len(g["params"]) == len(o["params"]) for g, o in zip(groups, own))):
        raise ValueError("not the groups of these parameters")
    index = {old: new for g, o in zip(groups, own) for old, new in zip(g["params"], o["params"])}
    for each in state.values():
        if not (isinstance(each, dict) and each.keys() == ADAM_MOMENTS
                and all(isinstance(t, torch.Tensor) and t.is_floating_point()
                        for t in each.values())):
            raise ValueError("not Adam's moments")
        step = each["step"]
        if step.numel() != 1 or step.item() < 0 or step.item() != round(step.item()):
            raise ValueError("a step that is not a count")
        if (each["exp_avg_sq"] < 0).any():  # its square root divides the step
            raise ValueError("a negative second moment")
    return {"state": {index[k]: v for k, v in state.items()}, "param_groups": own}


def moments_fit(optimizer):
    """Whether each of a loaded optimizer's Adam moments has its parameter's shape (moments has
    checked the step counts): torch loads any shapes, and the first step would fail on them."""
    return all(optimizer.state[param][key].shape == param.shape
               for group in optimizer.param_groups for param in group["params"]
               if param in optimizer.state for key in ("exp_avg", "exp_avg_sq"))


def tensors_problem(value):
    """What makes the tensors inside a state dict unloadable, or None: a nest too deep to walk,
    a tensor that is sparse or on the meta device, complex, or not finite (a diverged run's)."""
    try:
        found = list(tensors(value))
    except RecursionError:
        return "values nested too deep for a state dict"
    if any(t.layout != torch.strided or t.is_meta for t in found):
        return "sparse or meta tensors"
    if any(t.is_complex() for t in found):
        return "complex values"
    if not all(torch.isfinite(t).all() for t in found):
        return "non-finite values (a diverged run's)"
    return None


def tensors(value):
    """Every tensor inside a state dict (an optimizer's nests dicts and lists)."""
    if isinstance(value, torch.Tensor):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from tensors(item)
    elif isinstance(value, (list, tuple)):
        for item in value:
            yield from tensors(item)


# ---------------------------------------------------------------------- files
def write_atomically(path, write):
    """write(tmp_path), then a rename onto `path`: a crash leaves the old file or the new one,
    never half of one. A .tmp that a SIGKILL leaves mid-write is overwritten by the next write of
    that path; a run's folder is new, so its model.pt.tmp stays, and loading reads only model.pt
    (a missing one is said with the .tmp named)."""
    tmp = path + ".tmp"
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path, text):
    """A text file, written whole or not at all (write_atomically)."""
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    write_atomically(path, write)


def strict_json(value, **dumps):
    """json.dumps that a strict reader parses: a NaN or infinite float becomes null."""
    def finite(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: finite(x) for k, x in v.items()}
        return [finite(x) for x in v] if isinstance(v, (list, tuple)) else v

    return json.dumps(finite(value), allow_nan=False, **dumps)


def write_json(path, value):
    """A JSON file written whole, that a strict reader parses (strict_json)."""
    write_text(path, strict_json(value, indent=2))


def make_folder(output_dir, exp_name, seed, args):
    """A new run folder inside output_dir, never one that exists (two runs started in the same
    second get `__2`, ...), with args.json in it. Raises OSError when output_dir cannot hold it,
    and then leaves no folder behind that it made."""
    base = os.path.join(output_dir, f"{exp_name}__{seed}__{int(time.time())}")
    missing, parent = [], os.path.abspath(output_dir)
    while not os.path.exists(parent):
        missing.append(parent)
        parent = os.path.dirname(parent)
    run_dir, attempt, made = base, 1, []
    try:
        os.makedirs(output_dir, exist_ok=True)
        while True:
            try:
                os.mkdir(run_dir)  # atomic: of two runs racing for one name, one gets it
                break
            except FileExistsError:
                attempt += 1
                run_dir = f"{base}__{attempt}"
        made.append(run_dir)
        write_json(os.path.join(run_dir, "args.json"), args)  # a full disk refuses it here
    except OSError:
        for folder in made + missing:  # innermost first
            if os.path.isdir(folder) and not os.listdir(folder):
                os.rmdir(folder)
        raise
    return run_dir


def memory_bytes():
    """This machine's physical memory, infinite where the system does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # Windows has no sysconf
        return float("inf")


# ---------------------------------------------------------------------- a training run
class EpisodeTally:
    """What progress.csv records of the episodes in progress, one per env copy."""

    def __init__(self, num_envs, num_agents):
        self.returns, self.collisions = np.zeros((num_envs, num_agents)), np.zeros(num_envs)
        self.detections, self.success = np.zeros(num_envs), np.zeros(num_envs, dtype=bool)

    def add(self, rewards, info):
        """One step's rewards [E, N] and the world's info of it."""
        self.returns += rewards
        self.collisions += info["collisions"]
        self.detections += info["detected"].sum(axis=-1)
        self.success |= info["success"]


class TrainingRun:
    """One command of a script: its checkpoint (--eval-only, --init-from), its run folder, its
    progress.csv and bar, its stop, the saved model and the evaluation.

    modules: the networks and optimizers by the names model.pt keeps them under;
    policy_factory() gives the noise-free act_fn(obs, info) that evaluation runs."""

    def __init__(self, args, variant, modules, policy_factory):
        self.args, self.variant, self.modules = args, variant, modules
        self.policy_factory, self.run_dir, self.trained_from = policy_factory, None, args.init_from
        self.done_before, self.rows_before = (0, 0, 0), []  # of the run this one goes on
        self.stop_signals, self.diverged = [], False
        if args.eval_only:  # the policy is the actor's: a checkpoint of it alone will do
            saved = load_checkpoint(args.checkpoint, variant, {"actor": modules["actor"]}, args)
            origin = saved["args"].get("init_from", "")  # any string: eval.json takes a model's
            self.trained_from = origin if re.fullmatch(r"[^\x00-\x1f]{1,4000}\.pt", origin) else ""
        elif args.init_from:  # Adam's moments too (a fresh Adam's first steps are lr-sized),
            saved = load_checkpoint(args.init_from, variant, modules, args)  # this run's lr
            if saved["args"]["num_agents"] == args.num_agents:  # go on where that run stopped
                self.done_before = tuple(saved["trained_for"])
                self.rows_before = earlier_rows(args.init_from, self.done_before[0])
            print(f"from {args.init_from}, episode {self.done_before[0]}: the replay buffer "
                  "refills first")

    def replay_buffer(self, transition):
        """An array of args.buffer_size rows per field of `transition` ({name: (shape, dtype)}),
        refused with one sentence when it needs more than this machine's memory."""
        row_bytes = sum(math.prod(shape) * np.dtype(kind).itemsize
                        for shape, kind in transition.values())
        need, have = self.args.buffer_size * row_bytes, memory_bytes()
        if need > have:
            refuse(self.variant, f"--buffer-size {self.args.buffer_size} needs "
                                 f"{need / 2**30:,.1f} GiB of memory, more than this machine's "
                                 f"{have / 2**30:.1f} GiB")
        return {key: np.zeros((self.args.buffer_size, *shape), dtype=kind)
                for key, (shape, kind) in transition.items()}

    def begin(self):
        """Every check has passed: the run folder, progress.csv (a resumed run's rows first) and
        its bar; from here Ctrl-C and SIGTERM only note themselves (an exception raised inside
        pymunk's C callbacks would be lost, and the run would go on)."""
        self.run_dir = self.run_dir or make_run_folder(self.args, self.variant)
        self.progress_path = os.path.join(self.run_dir, "progress.csv")
        returns = [f"return_agent_{i}" for i in range(self.args.num_agents)]
        header = PROGRESS_COLUMNS[:3] + returns + PROGRESS_COLUMNS[3:]
        rows = [row for row in self.rows_before if row.keys() == set(header)]
        try:
            self.file = open(self.progress_path, "w", newline="")
            self.writer = csv.writer(self.file)
            self.writer.writerow(header)
            self.writer.writerows([row[column] for column in header] for row in rows)
        except OSError as error:
            self.unwritable(["progress.csv"], error)
        self.start = time.time()
        self.wall_before = float(rows[-1]["wall_time"]) if rows else 0.0
        self.logged_steps = self.done_before[1]  # env steps of the episodes progress.csv counts
        self.bar = tqdm(total=self.args.total_episodes, initial=self.done_before[0], unit="ep",
                        desc=self.variant, dynamic_ncols=True)

        self.handlers = note_signals(self.stop_signals)

    def unwritable(self, names, error):
        """A file of the run that could not be written (a full disk, a file size limit): the
        script ends in one sentence, which says what is in the run folder."""
        reason = (error.strerror if isinstance(error, OSError) and error.strerror
                  else "the write failed: a full disk or a file size limit")  # torch's words
        refuse(self.variant, f"cannot write {' and '.join(names)} in {self.run_dir} ({reason}); "
                             "what was written before is there")

    def stop_requested(self):
        """Whether Ctrl-C or SIGTERM came: the update rounds of a step stop between rounds."""
        return bool(self.stop_signals)

    def should_stop(self, actions, losses=()):
        """Whether training stops here: Ctrl-C or SIGTERM came, or an action, or a loss that this
        run computed (not NOT_COMPUTED), is not finite (then it diverged)."""
        computed = [loss for loss in losses if loss is not NOT_COMPUTED]
        if not np.isfinite(actions).all() or not all(torch.isfinite(x) for x in computed):
            self.diverged = True
        return self.diverged or bool(self.stop_signals)

    def row(self, episodes, global_step, tally, losses, update_rounds):
        """A row of progress.csv for the episodes that just ended (an EpisodeTally)."""
        wall = time.time() - self.start
        sps = int((global_step - self.done_before[1]) / wall)
        team_return = tally.returns[:, 0].mean()
        try:
            self.writer.writerow([episodes, global_step, f"{team_return:.4f}",
                                  *[f"{r:.4f}" for r in tally.returns.mean(axis=0)],
                                  f"{tally.collisions.mean():.4f}",
                                  f"{tally.detections.mean():.4f}", f"{tally.success.mean():.4f}",
                                  *[f"{loss.item():.6f}" for loss in losses], sps,
                                  f"{self.wall_before + wall:.2f}"])
            self.file.flush()
        except OSError as error:
            self.bar.close()
            give_back(self.handlers)
            self.unwritable(["progress.csv"], error)
        self.logged_steps = global_step
        self.bar.update(episodes - self.bar.n)
        self.bar.set_postfix(team_return=f"{team_return:.1f}",
                             success=f"{tally.success.mean():.2f}", sps=sps, updates=update_rounds)

    def save(self, episodes, update_rounds):
        """model.pt and the learning curve, then the signals get their usual meaning back; after
        Ctrl-C or SIGTERM the script ends here (exit 130), after a divergence with one sentence.
        The env steps saved are those of the logged episodes: a resumed run goes on from them, as
        the steps of an episode a stop cut short are not in progress.csv."""
        global_step, unwritten = self.logged_steps, []
        self.bar.close()
        model_path = os.path.join(self.run_dir, "model.pt")
        try:
            self.file.close()
        except OSError as error:
            unwritten.append(("progress.csv", error))
        if not self.diverged:  # networks with NaN or inf weights are not worth a model.pt
            state = {"variant": self.variant, "args": dataclasses.asdict(self.args),
                     "trained_for": (episodes, global_step, update_rounds)}
            state |= {name: module.state_dict() for name, module in self.modules.items()}
            try:  # torch says a full disk with a RuntimeError
                write_atomically(model_path, lambda tmp: torch.save(state, tmp))
            except (OSError, RuntimeError) as error:
                unwritten.append(("model.pt", error))
        try:
            plot_progress(self.progress_path, os.path.join(self.run_dir, "learning_curve.png"))
        except OSError as error:
            unwritten.append(("learning_curve.png", error))
        give_back(self.handlers)
        if unwritten:
            self.unwritable([name for name, _ in unwritten], unwritten[0][1])
        if self.diverged:
            refuse(self.variant, f"training diverged by update round {update_rounds} (a "
                                 f"non-finite loss or action): no model saved, progress.csv and "
                                 f"learning_curve.png up to episode {episodes} are in "
                                 f"{self.run_dir}; smaller learning rates may hold")
        print(f"{episodes} episodes, {global_step} env steps, {update_rounds} update rounds "
              f"in {time.time() - self.start:.0f} s; run folder {self.run_dir}")
        if self.stop_signals:
            print(f"interrupted: model, progress.csv and learning_curve.png saved in "
                  f"{self.run_dir}; evaluate them with\n  python {self.variant}.py --eval-only "
                  f"--checkpoint {shlex.quote(model_path)}")
            sys.exit(130)

    def evaluate(self):
        """The final evaluation (noise-free, env_wargame.evaluate) into eval.json. Ctrl-C and
        SIGTERM are only noted here too, and the rollouts stop at their next step: the script ends
        with one sentence (exit 130), the model already saved, no eval.json written."""
        self.run_dir = self.run_dir or make_run_folder(self.args, self.variant)
        signals = []
        handlers = note_signals(signals)
        try:
            return evaluate(self.run_dir, self.policy_factory, self.args, self.variant,
                            self.trained_from, stop=lambda: bool(signals))
        except OSError as error:  # eval.json or a picture
            self.unwritable(["the evaluation's files"], error)
        except KeyboardInterrupt:
            name = signal.Signals(signals[0]).name if signals else "SIGINT"
            print(f"{self.variant}.py: evaluation stopped by {name}: no eval.json written in "
                  f"{self.run_dir}", file=sys.stderr)
            sys.exit(130)
        finally:
            give_back(handlers)


def note_signals(noted):
    """From here Ctrl-C and SIGTERM only append themselves to the list `noted`; returns the
    handlers they had, for give_back."""
    return {s: signal.signal(s, lambda signum, frame: noted.append(signum))
            for s in (signal.SIGINT, signal.SIGTERM)}


def give_back(handlers):
    """The signals' handlers as note_signals found them."""
    for stop, handler in handlers.items():
        signal.signal(stop, handler)


def earlier_rows(checkpoint, episodes):
    """The rows of the progress.csv beside a checkpoint (beside the file a link names), up to its
    episode count: the start of a resumed run's progress.csv; none when there is no such file or it
    cannot be read."""
    path = os.path.join(os.path.dirname(os.path.realpath(checkpoint)), "progress.csv")
    try:
        with open(path, newline="") as f:
            return [row for row in csv.DictReader(f) if int(row["episode"]) <= episodes]
    except (OSError, ValueError, KeyError, TypeError, csv.Error, UnicodeDecodeError):
        return []


def make_run_folder(args, variant):
    """A new <output_dir>/<exp_name>__<seed>__<time> with args.json, made once every check has
    passed, so that a refused command leaves nothing behind; a folder that cannot be made ends the
    script with one sentence."""
    try:
        return make_folder(args.output_dir, args.exp_name, args.seed, dataclasses.asdict(args))
    except OSError as error:
        refuse(variant, f"--output-dir {args.output_dir} cannot hold a run folder: "
                        f"{error.strerror or error}")


# ---------------------------------------------------------------------- what a run shows
def plot_progress(csv_path, png_path):
    """The learning curve of a script's progress.csv: team return and success per episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    episodes = np.array([float(r["episode"]) for r in rows])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for ax, key, label in [(top, "team_return", "team return (training episode)"),
                           (bottom, "success", "success")]:
        values = np.array([float(r[key]) for r in rows])
        window = max(1, len(values) // 20)
        if rows:  # a run stopped in its first episodes has an empty curve, and says so
            ax.plot(episodes, values, alpha=0.3)
            ax.plot(episodes[window - 1:], np.convolve(values, np.ones(window) / window, "valid"))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    bottom.set_xlabel("episode")
    title = os.path.basename(os.path.dirname(csv_path))
    top.set_title(title if rows else f"{title}: no episode finished")
    fig.savefig(png_path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def evaluate(run_dir, policy_factory, args, variant, trained_from="", stop=None):
    """A script's evaluation (env_wargame.evaluate) at args.num_agents and at each of
    args.eval_num_agents: eval.json, a printed line each, the first episode's trajectory.png
    (trajectory_N6.png for 6 UAVs, ...) and, with args.capture_gif, trajectory.gif at the
    training N. trained_from: the checkpoint the model trained on from, a chain to trace. stop():
    True once the evaluation is to end, which it then does by KeyboardInterrupt at the next step
    or picture."""
    results, world = {}, world_options(args)
    for n in dict.fromkeys([args.num_agents, *args.eval_num_agents]):
        results[n], frames = env_wargame.evaluate(policy_factory, n, args.eval_episodes,
                                                  args.eval_max_steps, record_frames=True,
                                                  stop=stop, **world)
        name = os.path.join(run_dir, "trajectory" + ("" if n == args.num_agents else f"_N{n}"))
        pictures = [name + ".png"] + [name + ".gif"] * (args.capture_gif and n == args.num_agents)
        for path in pictures:
            env_wargame.render_episode(frames, path, title=f"{variant}, N = {n}, episode 0")
            if stop and stop():
                raise KeyboardInterrupt
        print(describe(results[n]))
    evaluation = results.pop(args.num_agents)
    evaluation["by_num_agents"] = {str(n): r for n, r in results.items()}
    evaluation["init_from"] = trained_from
    write_json(os.path.join(run_dir, "eval.json"), evaluation)
    print(f"evaluation written to {os.path.join(run_dir, 'eval.json')}")
    return evaluation


def describe(stats):
    """The printed lines of an evaluation: its summary, then the k-th target's timing."""
    steps = "never" if stats["steps_to_goal_mean"] is None else f"{stats['steps_to_goal_mean']:.1f}"
    return (f"eval N={stats['num_agents']}: normalized score {stats['normalized_score']:.3f}, "
            f"success {stats['success_rate']:.2f}, steps to goal {steps}, targets covered "
            f"{stats['coverage_at_end']:.2f} at the end ({stats['coverage_mean']:.2f} on average), "
            f"return per agent {np.mean(stats['return_per_agent']):.2f}, collisions "
            f"{stats['collisions']:.2f}, at the end {stats['target_gap_at_end']:.3f} from a target "
            f"and {stats['speed_at_end']:.3f} units/s, decision {stats['decision_ms']:.3f} ms\n"
            f"  k-th target first covered by step {timing(stats['kth_target_steps_median'])} "
            f"(oracle {timing(stats['oracle']['kth_target_steps_median'])}), flight until all "
            f"are {timing([stats['flight_to_goal_median']], '.2f')} "
            f"(oracle {timing([stats['oracle']['flight_to_goal_median']], '.2f')}), medians")


def timing(values, spec="g"):
    """Medians as 5/8/13, a "-" for one that is never reached."""
    return "/".join("-" if v is None else format(v, spec) for v in values)
