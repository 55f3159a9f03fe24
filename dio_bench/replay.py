"""Watch a trained policy: a stored trial's model, rendered, with the oracle's answers drawn on.

``dio-bench replay TRIAL_ID`` loads the trial's final model (kept beside the store by the
sweep, :meth:`dio_bench.store.Store.model_path`) with the trial's algorithm, rebuilds the
scenario from the stored spec, and plays deployment episodes exactly as the harness deploys
(deterministic policy, the environment's reward only, the trial's deployment seeds: episode k
of the replay is episode k of the trial's deployment). Every frame shows the state s_t and,
below it, the action a_t the policy chose and P(L | s_t, a_t) for every label of the rule pack
the trial read (the scenario's pack for a trial that read none), asked before the step; the
last frame of an episode shows its outcome. The frames are written as an animated GIF with
Pillow (which matplotlib already depends on).

Single-environment scenarios only (a multi-agent scenario's deployment is its own ``deploy``
hook); the environment must render ``rgb_array`` frames (``make_env(render_mode=...)``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dio_bench.errors import DioError

#: frames larger than this (pixels, longer side) are scaled down
MAX_SIDE = 640
#: the GIF's frame rate at most (environments announce theirs in ``metadata["render_fps"]``)
MAX_FPS = 4
#: how long the outcome frame of each episode is held, in frame durations
HOLD = 4


@dataclass
class Replayed:
    path: Path
    frames: int
    episodes: int
    outcomes: list[str] = field(default_factory=list)


def find_trial(store, trial_id: str) -> dict[str, Any]:
    """The finished trial ``trial_id`` (or the only one whose id starts with it)."""
    rows = store.trials(trial_id=trial_id)
    if rows.empty and trial_id:
        every = store.trials()
        rows = every[every["trial_id"].str.startswith(trial_id)]
        if len(rows) > 1:
            raise DioError(f"trial id prefix {trial_id!r} matches {len(rows)} trials in "
                           f"{store.path}; give more of it")
    if rows.empty:
        raise DioError(f"no trial {trial_id!r} in {store.path}")
    row = rows.iloc[0].to_dict()
    if row["status"] != "done":
        raise DioError(f"trial {row['trial_id']} failed ({row['error']}); there is no policy "
                       f"to replay")
    return row


def _rules(spec: dict[str, Any], scenario) -> Path:
    rules = spec.get("rules")
    if not rules:
        return Path(scenario.rules)
    path = Path(rules)
    if not path.exists():
        from dio_bench.scenarios import rule_pack

        shipped = rule_pack(path.name)
        if not shipped.exists():
            raise DioError(f"the trial's rule pack {rules} is gone")
        path = shipped
    return path


#: the largest policy weights, and the largest ``data`` record, read from a stored model
MAX_WEIGHTS_BYTES = 512 << 20
MAX_DATA_BYTES = 16 << 20


def load_model(spec: dict[str, Any], path: Path, scenario=None, trust_models: bool = False):
    """The trial's policy (on the CPU), without running anything the model file holds.

    A stored model is data from whoever handed the store over: SB3's own ``load`` unpickles
    every ``:serialized:`` entry of the zip's ``data`` (code, in a crafted file). So by default
    only the policy's weights are read (``policy.pth``, through ``torch.load(weights_only=
    True)``) into a learner rebuilt from the trial's own spec (algorithm, hyperparameters) on
    the scenario's spaces. ``trust_models``: load it with SB3's ``load``, unpickling included.
    """
    from dio_bench import algorithms

    if not trust_models:
        return _weights_only(spec, path, scenario)
    algo = algorithms.get(spec["algo"])
    try:
        return algo.cls().load(path, device="cpu")
    except Exception as first:  # noqa: BLE001 - e.g. a masked learner's model
        if algo.masked_target is None:
            raise DioError(f"cannot load the model {path}: {first}") from None
        try:
            return algo.cls(masked=True).load(path, device="cpu")
        except Exception:  # noqa: BLE001
            raise DioError(f"cannot load the model {path}: {first}") from None


def _weights_only(spec: dict[str, Any], path: Path, scenario):
    import io
    import json
    import warnings
    import zipfile

    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from dio_bench import algorithms, methods

    try:
        with zipfile.ZipFile(path) as z:
            info, data = z.getinfo("policy.pth"), z.getinfo("data")
            if info.file_size > MAX_WEIGHTS_BYTES or data.file_size > MAX_DATA_BYTES:
                raise DioError(f"{path}: larger than a model here can be")
            serialized = _serialized_keys(json.loads(z.read(data)))
            state = torch.load(io.BytesIO(z.read(info)), map_location="cpu", weights_only=True)
    except (OSError, KeyError, zipfile.BadZipFile, RuntimeError, ValueError) as err:
        raise DioError(f"cannot read the policy weights of {path} ({type(err).__name__}: "
                       f"{str(err)[:200]})") from None
    algo = algorithms.get(spec["algo"])
    hp = dict(spec["hyperparams"])
    if "buffer_size" in hp:  # a replay needs no replay buffer
        hp["buffer_size"] = 1
    masked = methods.get(spec["method"]).masking and algo.masked_target is not None
    with warnings.catch_warnings():  # one env instead of the trial's n_envs: SB3 warns, and
        warnings.simplefilter("ignore")  # no rollout is ever collected here
        model = algorithms.build(spec["algo"], DummyVecEnv([lambda: scenario.env()]), hp,
                                 int(spec["seed"]), masked=masked)
    # a genuine model's data are the learner's own attributes (SB3 saves its __dict__); an
    # entry that no learner of this trial has is something someone put there (never unpickled
    # here, and refused so that nobody loads it by mistake)
    extra = sorted(serialized - set(vars(model)))
    if extra:
        raise DioError(f"{path} carries serialized objects a model of this trial does not have "
                       f"({', '.join(repr(k) for k in extra[:3])}): refusing it (--trust-models "
                       "loads it with SB3, running them)")
    try:
        model.policy.load_state_dict(state)
    except (RuntimeError, TypeError) as err:
        raise DioError(f"{path}: its weights do not fit the trial's policy "
                       f"({str(err).splitlines()[0][:200]})") from None
    return model


def _serialized_keys(data: Any) -> set[str]:
    """The entries of an SB3 zip's ``data`` that SB3's loader would unpickle."""
    if not isinstance(data, dict):
        raise ValueError("the model's data is not a mapping")
    return {str(k) for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}


def _action_name(env, action) -> str:
    """``3`` or, where the environment names its actions, ``3 (LANE_LEFT)``: from an
    ``action_names`` sequence on the unwrapped env, or highway-env's meta-action table."""
    e = env.unwrapped
    names = getattr(e, "action_names", None)
    if names is None:
        names = getattr(getattr(e, "action_type", None), "actions", None)
    try:
        return f"{action} ({names[int(action)]})" if names is not None else str(action)
    except (IndexError, KeyError, TypeError, ValueError):
        return str(action)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # an old Pillow without scalable default font
        return ImageFont.load_default()


def _frame(rgb: np.ndarray, lines: list[str], probs: dict[str, float] | None,
           labels: dict[str, float], max_side: int):
    """The rendered state with a caption bar: text lines and one bar per label."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.asarray(rgb, dtype=np.uint8)).convert("RGB")
    scale = min(1.0, max_side / max(img.size))
    if scale < 1.0:
        img = img.resize((max(1, int(img.width * scale)), max(1, int(img.height * scale))),
                         Image.NEAREST)
    width = max(img.width, 360)
    rows = len(lines) + (len(labels) if probs is not None else 0)
    canvas = Image.new("RGB", (width, img.height + 8 + 16 * rows), "white")
    canvas.paste(img, ((width - img.width) // 2, 0))
    draw = ImageDraw.Draw(canvas)
    font = _font(13)
    y = img.height + 4
    for line in lines:
        draw.text((6, y), line, fill="black", font=font)
        y += 16
    if probs is not None:
        for label, p in probs.items():
            bad = labels.get(label, -1.0) < 0
            colour = (200, 40, 40) if bad else (40, 140, 60)
            x0, x1 = 120, width - 60
            draw.text((6, y), f"P({label})", fill="black", font=font)
            draw.rectangle([x0, y + 2, x1, y + 12], outline=(160, 160, 160))
            draw.rectangle([x0, y + 2, x0 + int((x1 - x0) * p), y + 12], fill=colour)
            draw.text((x1 + 6, y), f"{p:.2f}", fill="black", font=font)
            y += 16
    return canvas


def replay(trial_id: str, results: str | Path | None = None, out: str | Path = "episode.gif",
           episodes: int = 1, max_steps: int = 500, max_side: int = MAX_SIDE,
           trust_rules: bool = False, trust_models: bool = False) -> Replayed:
    """Render ``episodes`` deployment episodes of a stored trial into the GIF ``out``.

    Trust is the user's, never the store's: the trial's rule pack is read as untrusted unless
    ``trust_rules``, and its model as weights only unless ``trust_models``, whatever the
    stored record says."""
    from dio_bench.scenarios import episode_seeds
    from dio_bench.oracle import Oracle
    from dio_bench.scenarios import OUTCOMES, setting
    from dio_bench.store import Store

    if episodes < 1:
        raise DioError(f"--episodes must be >= 1, got {episodes}")
    if max_steps < 1:
        raise DioError(f"--max-steps must be >= 1, got {max_steps}")
    store = Store(results, create=False)
    try:
        row = find_trial(store, trial_id)
        model_path = store.model_path(row["trial_id"])
    finally:
        store.close()
    if not model_path.exists():
        raise DioError(f"trial {row['trial_id']} has no saved model ({model_path} is missing: "
                       f"it ran before models were kept; run it again in another store)")
    spec = row["spec"]
    scenario = setting(spec["scenario"], spec["params"])
    if scenario.deploy is not None or scenario.make_vec is not None:
        raise DioError(f"replay renders single-environment scenarios; {scenario.name} is "
                       f"deployed by its own hook (multi-agent)")
    model = load_model(spec, model_path, scenario, trust_models=trust_models)
    oracle = Oracle.from_file(_rules(spec, scenario), trusted=trust_rules)
    # no sound device needed (pygame, highway-env's renderer, opens one otherwise)
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    try:
        env = scenario.env(render_mode="rgb_array")
    except TypeError as err:
        raise DioError(f"{scenario.name}'s environment does not take a render_mode: {err}") \
            from None
    arm = (spec["method"] if spec["method"] == "none"
           else f"{spec['method']} alpha={spec['alpha']:g}")
    head = f"{scenario.name}, {spec['algo']} {arm}, seed {spec['seed']}"
    frames, outcomes, holds = [], [], []
    try:
        for k, ep_seed in enumerate(episode_seeds(int(spec["seed"]), episodes)):
            obs, _ = env.reset(seed=ep_seed)
            ret, t, outcome = 0.0, 0, None
            while True:
                action, _ = model.predict(obs, deterministic=True)
                action = int(action) if np.ndim(action) == 0 else action
                probs = oracle.query(scenario.adapter(env.unwrapped, action))
                rgb = env.render()
                if rgb is None:
                    raise DioError(f"{scenario.name}'s environment rendered nothing in "
                                   f"rgb_array mode")
                caption = [head, f"episode {k + 1}/{episodes}, step {t}, "
                                 f"action {_action_name(env, action)}"]
                frames.append(_frame(rgb, caption, probs, oracle.labels, max_side))
                obs, r, terminated, truncated, info = env.step(action)
                ret += float(r)
                t += 1
                if terminated or truncated:
                    outcome = info.get("outcome")
                    if outcome not in OUTCOMES:
                        outcome = f"invalid outcome {outcome!r}"
                    break
                if t >= max_steps:
                    outcome = f"cut after {max_steps} steps"
                    break
            outcomes.append(str(outcome))
            last = _frame(env.render(), [head, f"episode {k + 1}/{episodes}, {t} steps, "
                                               f"outcome: {outcome}, return {ret:.2f}"],
                          None, oracle.labels, max_side)
            frames.append(last)
            holds.append(len(frames) - 1)
    finally:
        env.close()
    return Replayed(_write_gif(frames, set(holds), Path(out), env), len(frames), episodes,
                    outcomes)


def _write_gif(frames, holds: set[int], path: Path, env) -> Path:
    from PIL import Image

    fps = min(float(getattr(env, "metadata", {}).get("render_fps") or MAX_FPS), MAX_FPS)
    size = (max(f.width for f in frames), max(f.height for f in frames))
    same = []
    for f in frames:
        if f.size != size:
            canvas = Image.new("RGB", size, "white")
            canvas.paste(f, (0, 0))
            f = canvas
        same.append(f)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        step = int(1000 / fps)
        same[0].save(path, format="GIF", save_all=True, append_images=same[1:], loop=0,
                     duration=[step * (HOLD if i in holds else 1) for i in range(len(same))])
    except OSError as err:
        raise DioError(f"cannot write {path}: {err.strerror or err}") from None
    return path
