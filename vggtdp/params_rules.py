"""The rules between params sections (each section checks its own keys in its dataclass): the methods and
the pipeline's stage families, cameras against the recorded views, tasks that exist, and seed sets that
must not overlap. Each broken rule is a ConfigError naming the key to change."""

from __future__ import annotations

import dataclasses

from vggtdp import methods
from vggtdp.checks import check as _check
from vggtdp.checks import check_cameras as _check_cameras
from vggtdp.params_convert import convert


def check_params(params) -> None:
    """Check `params` (a vggtdp.config.Params) across sections; the method sections are built into their
    dataclasses here, each from its own folder's configuration.py. MetaWorld itself is not imported: a
    task's name is checked where its env is made (vggtdp.envs.metaworld_env.check_task)."""
    _check(len(params.tasks) > 0, "tasks", params.tasks, "list at least one MetaWorld v3 task")
    _check(len(params.methods) > 0, "methods", params.methods, f"list at least one of {methods.available()}")
    for name, raw in list(params.methods.items()):
        if not dataclasses.is_dataclass(raw):
            # every key, as every other section (a params file's section is complete, or merged over params.yaml's)
            params.methods[name] = convert(methods.get(name).config, raw, f"methods.{name}", required=True)
    for group in ("token_methods", "demo_methods"):  # what runs; a method under `methods` in neither does not
        for name in getattr(params.pipeline, group):
            _check(name in params.methods, f"pipeline.{group}", name, f"is not under `methods` {sorted(params.methods)}")
            reads_tokens = methods.get(name).reads_tokens
            right = "token_methods" if reads_tokens else "demo_methods"
            _check(group == right, f"pipeline.{group}", name,
                   f"{name} {'reads' if reads_tokens else 'does not read'} the token store: list it under "
                   f"pipeline.{right}")
    _check(len(params.run_methods) > 0, "pipeline", params.pipeline,
           f"list at least one of the methods {sorted(params.methods)} under token_methods or demo_methods")
    _check(not (params.augment.shifted_copies and params.demos.view_augment.copies), "augment.shifted_copies",
           params.augment.shifted_copies, "must be 0 with demos.view_augment.copies above 0: a training frame takes "
           "one kind of copy, shifted views or moved cameras, not both")
    if params.encoder.cameras is not None:
        _check_cameras("encoder.cameras", params.encoder.cameras, params.env.cameras, "the recorded env.cameras")
    for task in params.tasks:
        _check(task.endswith("-v3"), f"tasks.{task}", task, "must be a MetaWorld v3 task (its name ends in -v3)")
    _check(params.viewpoint.task in params.tasks, "viewpoint.task", params.viewpoint.task,
           f"must be one of the pipeline's tasks {sorted(params.tasks)}")
    _check(params.viewpoint.method in params.run_methods, "viewpoint.method", params.viewpoint.method,
           f"must be one of the methods that run {params.run_methods} (pipeline)")
    for name in params.run_methods:
        _check(not methods.get(name).reads_goal_frames(params.methods[name]) or params.goal_frames.episodes >= 2,
               "goal_frames.episodes", params.goal_frames.episodes,
               f"must be >= 2 for methods.{name}.goal_estimator: frames (its estimator fits on them)")
    for name, config in params.methods.items():  # a method's own rules against other sections
        if hasattr(config, "check_with"):
            config.check_with(params)
    if params.eval.n_action_steps is not None:
        limit = params.policy.horizon - params.policy.n_obs_steps + 1
        _check(params.eval.n_action_steps <= limit, "eval.n_action_steps", params.eval.n_action_steps,
               f"must be <= policy.horizon - policy.n_obs_steps + 1 = {limit}")
    if params.viewpoint.cameras is not None:
        _check_cameras("viewpoint.cameras", params.viewpoint.cameras, params.encoder_cameras,
                       "the encoder's views")
    for task in params.tasks:
        budget = params.tasks[task].train_steps
        _check(budget is None or budget >= 1, f"tasks.{task}.train_steps", budget, "must be >= 1 or null")
        demos = params.demos_for(task)
        # the evaluator replays the first demo_episodes demos: more would silently replay fewer
        _check(params.eval.demo_episodes <= demos.n_episodes, "eval.demo_episodes", params.eval.demo_episodes,
               f"must be <= {task}'s demos ({demos.n_episodes})")
        demo_seeds = range(demos.seed, demos.seed + demos.max_attempts)
        protocol = range(params.eval.seed, params.eval.seed + max(len(params.eval.protocol_seeds),
                                                                 params.viewpoint.n_episodes))
        overlap = set(demo_seeds) & set(protocol)
        _check(not overlap, "eval.seed", params.eval.seed,
               f"evaluation seeds must differ from {task}'s demo seeds {demo_seeds.start}..{demo_seeds.stop - 1}")
        _check(not set(protocol) & set(range(params.eval.check_seed, params.eval.check_seed + params.eval.check_episodes)),
               "eval.check_seed", params.eval.check_seed,
               f"check seeds must differ from the protocol's {protocol.start}..{protocol.stop - 1} (eval.seed, "
               f"eval.n_episodes{', eval.snapshots, eval.fresh_seeds' if params.eval.fresh_seeds else ''})")
        for name, first, count in (("eval.check_seed", params.eval.check_seed, params.eval.check_episodes),
                                   ("diagnose.seed", params.diagnose.seed, params.diagnose.n_episodes)):
            _check(not set(demo_seeds) & set(range(first, first + count)), name, first,
                   f"these seeds must differ from {task}'s demo seeds {demo_seeds.start}..{demo_seeds.stop - 1}")
        # a goal estimator fitted on evaluation or demo episodes would have seen what it is scored on
        goal_seeds = set(params.goal_frames.seeds)
        for what, seeds in ((f"{task}'s demo seeds", demo_seeds), ("the protocol's seeds (eval.seed)", protocol),
                            ("the check seeds (eval.check_seed)",
                             range(params.eval.check_seed, params.eval.check_seed + params.eval.check_episodes)),
                            ("the diagnose seeds (diagnose.seed)", params.diagnose.seeds)):
            if goal_seeds & set(seeds):
                _check(False, "goal_frames.seed", params.goal_frames.seed,
                       f"goal frame seeds must differ from {what} {min(seeds)}..{max(seeds)}")
