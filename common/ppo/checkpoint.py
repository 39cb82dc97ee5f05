"""Training checkpoints: atomic, pruned to the last N, loaded without running arbitrary code.

A checkpoint is one torch file holding only tensors and plain data: the policy (its settings and weights
as policy bytes, ``common.wire.tensors.policy_to_bytes``: the one format a policy takes wherever it leaves
a process), the Learner's other state (optimiser, learning rate, KL-stop count, update and env-step
counters, shuffling generator, PPO settings), the preset's name and the env
settings that shape the observation (``observation_settings``: the BEV table; empty for the paper's),
the RNG states of torch, numpy's global generator and Python's ``random``, and the caller's ``extra``
dict (e.g. the run configuration). It is written to a temporary file in the same directory, flushed to
disk and renamed over the final name, so a crash leaves either the old set of files or the new one.
Loading uses ``torch.load(weights_only=True)``, which refuses anything but tensors and plain containers; a
file that cannot be read that way (cut short, overwritten, not a torch file, a learner state with parts
missing) raises CheckpointReadError naming the file and why, in words of ours: torch's own text (which may
advise unsafe loading) never reaches the user. Files of format 1 (the policy's weights as tensors in the
learner state, its settings under "policy_config") are read as before; readers see both formats in that
in-memory layout (``read_payload``).
"""

from __future__ import annotations

import copy
import io
import math
import pickle
import random
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.atomic_file import write_atomically
from common.config import differences, from_dict, to_dict
from common.policy import SPEED_SETTINGS, Policy, PolicyConfig
from common.ppo.update import Learner
from common.wire.schema import WireError
from common.wire.tensors import policy_from_bytes, policy_to_bytes, state_dict_from_weights

FORMAT_VERSION = 2
"""2: the policy as policy bytes (its weights no longer in the learner state, nor its settings apart)."""
READABLE_FORMATS = (1, 2)
CHECKPOINT_NAME = re.compile(r"^checkpoint_(\d{9})\.pt$")
RUN_SETTINGS = "run_config"
"""The key of ``extra`` under which training records its run's settings (a RunConfig's table, as run.toml
holds it: env_id, env, preset, policy, ppo, ...; common/run_config.py)."""
EARLIER_RUN_SETTINGS = ("train_config", "learner_config")
"""Where checkpoints written before RUN_SETTINGS kept them (planrl train's and the learner's own configs,
with env_id and env at the top as well): still read, so older runs and models evaluate and resume."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written; the message names the file and the reason."""


class CheckpointReadError(ValueError):
    """A file that is not a readable checkpoint; the message names it and says why."""


def _why_unreadable(error: BaseException, size: int | None) -> str:
    """Why torch could not load a file, in our words (torch's text may suggest weights_only=False)."""
    if size == 0:
        return "the file is empty"
    if isinstance(error, pickle.UnpicklingError) and "Unsupported global" in str(error):
        return ("it holds Python objects other than tensors and plain data, which are never loaded (overwritten "
                "by another program, or not a PlanRL checkpoint)")
    if isinstance(error, (EOFError, zipfile.BadZipFile)) or "PytorchStreamReader" in str(error) \
            or "zip archive" in str(error):
        return "it is cut short or damaged (not a complete torch file: a write that did not finish?)"
    return "it is not a torch checkpoint file, or it is damaged (cut short or overwritten)"


def read_payload(source: str | Path | bytes) -> tuple[str, dict[str, Any]]:
    """(name, contents) of a checkpoint file or its bytes, loaded without running code; CheckpointReadError
    naming it and why when it is not a readable checkpoint of this format."""
    name = "checkpoint bytes" if isinstance(source, bytes) else str(source)
    size = len(source) if isinstance(source, bytes) else None
    try:
        if size is None:
            size = Path(source).stat().st_size
        payload = torch.load(io.BytesIO(source) if isinstance(source, bytes) else Path(source), map_location="cpu",
                             weights_only=True)
    except FileNotFoundError:
        raise CheckpointReadError(f"{name}: no such file") from None
    except OSError as error:
        raise CheckpointReadError(f"{name}: cannot be read: {error.strerror or error}") from None
    except Exception as error:  # noqa: BLE001 - torch raises many kinds for a file that is not a checkpoint
        raise CheckpointReadError(f"{name}: {_why_unreadable(error, size)}") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("learner"), dict):
        raise CheckpointReadError(f"{name}: not a PlanRL checkpoint (no learner state in it)")
    if payload.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{name}: checkpoint format {payload.get('format')!r}, this code reads "
                         f"{' and '.join(map(str, READABLE_FORMATS))}")
    return name, _in_memory(name, payload)


def _in_memory(name: str, payload: dict[str, Any]) -> dict[str, Any]:
    """The payload as readers see it whatever its format: the policy's state_dict under learner["policy"]
    and its settings under "policy_config"."""
    if payload["format"] == 1:
        return payload
    try:
        policy = payload["policy"]
        weights = policy_from_bytes(policy.numpy().tobytes() if isinstance(policy, torch.Tensor) else policy)
    except KeyError:
        raise CheckpointReadError(f"{name}: no policy in it") from None
    except WireError as error:
        raise CheckpointReadError(f"{name}: its policy is damaged ({error})") from None
    memory = {key: value for key, value in payload.items() if key != "policy"}
    memory["learner"] = {**payload["learner"], "policy": state_dict_from_weights(weights)}
    memory["policy_config"] = dict(weights.policy)
    return memory


def _in_file(payload: dict[str, Any]) -> dict[str, Any]:
    """Inverse of ``_in_memory``: the layout written to a file, the policy as policy bytes."""
    learner = payload["learner"]
    policy = policy_to_bytes(learner["policy"], payload["policy_config"], learner["update_count"],
                             learner["env_steps"])
    kept = {key: value for key, value in payload.items() if key != "policy_config"}
    # As a uint8 tensor, stored raw: torch.save's pickle protocol 2 writes ``bytes`` as latin-1 text in
    # UTF-8, half again their size, and torch.load's safe unpickler warns on the protocols that do not.
    return {**kept, "format": FORMAT_VERSION, "policy": torch.frombuffer(bytearray(policy), dtype=torch.uint8),
            "learner": {key: value for key, value in learner.items() if key != "policy"}}


def checkpoint_path(directory: str | Path, update_count: int) -> Path:
    return Path(directory) / f"checkpoint_{update_count:09d}.pt"


def list_checkpoints(directory: str | Path) -> list[Path]:
    """Checkpoint files in ``directory``, oldest update first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if CHECKPOINT_NAME.match(p.name))


def latest_checkpoint(directory: str | Path) -> Path | None:
    found = list_checkpoints(directory)
    return found[-1] if found else None


def _rng_state() -> dict[str, Any]:
    numpy_state = np.random.get_state()
    python_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {
            "keys": torch.from_numpy(numpy_state[1].astype(np.int64)),
            "position": int(numpy_state[2]),
            "has_gauss": int(numpy_state[3]),
            "cached_gaussian": float(numpy_state[4]),
        },
        "python": [python_state[0], list(python_state[1]), python_state[2]],
    }


def _restore_rng(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    numpy_state = state["numpy"]
    np.random.set_state(
        (
            "MT19937",
            numpy_state["keys"].numpy().astype(np.uint32),
            numpy_state["position"],
            numpy_state["has_gauss"],
            numpy_state["cached_gaussian"],
        )
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def save_checkpoint(
    directory: str | Path, learner: Learner, extra: dict[str, Any] | None = None, keep: int = 5, *,
    preset: str = "", env: dict[str, Any] | None = None,
) -> Path:
    """Write ``checkpoint_<update>.pt`` atomically and delete all but the newest ``keep``; returns its path.

    ``preset`` (common/presets.py) and ``env``, the env settings the run trained with, are recorded so
    evaluation rebuilds the same observation; only env's ``bev`` table is kept for that. A failed write
    (full disk, read-only folder) raises CheckpointWriteError and leaves the older files.
    """
    if keep < 1:
        raise ValueError(f"keep must be at least 1, got {keep}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    payload = _in_file({
        "learner": learner.state_dict(),
        "policy_config": to_dict(learner.policy.config),
        "preset": preset,
        "observation": {"bev": dict((env or {})["bev"])} if (env or {}).get("bev") else {},
        "rng": _rng_state(),
        "extra": extra or {},
    })
    final = checkpoint_path(directory, learner.update_count)
    # Serialised in memory first: torch.save straight into the file turns a full disk into an unrelated
    # "PytorchStreamWriter failed" error; writing bytes raises the OSError that says what happened.
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    try:
        write_atomically(final, lambda stream: stream.write(buffer.getbuffer()))
    except OSError as error:
        raise CheckpointWriteError(f"checkpoint {final} not written: {error.strerror or error}") from error
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
    return final


def load_checkpoint(path: str | Path, learner: Learner, restore_rng: bool = True) -> dict[str, Any]:
    """Restore ``learner`` (and the global RNGs) from ``path``; returns the saved ``extra`` dict."""
    # Loaded on the CPU: the policy and optimiser copy their tensors to their own device, and the RNG and
    # generator states must be CPU byte tensors.
    _, payload = read_payload(Path(path))
    if "optimizer" not in payload["learner"]:
        raise ValueError(f"{path}: an exported policy (planrl export) holds no optimizer state; training "
                         "resumes only from a training checkpoint")
    before = copy.deepcopy(learner.state_dict())
    rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}

    def restore_before() -> None:
        # A state that loads part-way must never leave the learner (or the RNGs) half restored.
        learner.load_state_dict(before)
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])

    try:
        learner.load_state_dict(payload["learner"])
    except ValueError:  # other PPO settings, or an optimiser of another network: the caller refuses it
        restore_before()
        raise
    except Exception as error:  # noqa: BLE001 - anything else is a damaged file
        restore_before()
        raise _damaged(path, error) from None
    try:
        if restore_rng:
            _restore_rng(payload["rng"])
        extra = payload["extra"]
        if not isinstance(extra, dict):
            raise TypeError("extra is not a table")
    except Exception as error:  # noqa: BLE001 - a damaged file
        restore_before()
        raise _damaged(path, error) from None
    return extra


def start_from_policy(path: str | Path, learner: Learner, env: dict[str, Any] | None = None) -> dict[str, Any]:
    """Give a new run's ``learner`` the policy in ``path`` (a training checkpoint or ``planrl export``'s
    file): its weights, its update and env-step counts (the run's budget counts on from them) and, where
    the run keeps the file's ``ppo.learning_rate``, the rate its KL rule had reached (a run that sets a
    rate of its own starts at that rate); the optimiser starts afresh. Returns the file's extra.
    ValueError naming the difference when its network or its observation (``env``'s BEV) is not the run's."""
    name, payload = read_payload(Path(path))
    state = payload["learner"]
    saved = _network(from_dict(PolicyConfig, payload["policy_config"]), _observation_settings(payload).get("bev"))
    now = _network(learner.policy.config, (env or {}).get("bev"))
    differs = [f"{key}: {old!r} -> {new!r}" for key, (old, new) in differences(saved, now)]
    if differs:
        preset = payload.get("preset") or "unrecorded"
        raise ValueError(f"{name}: its network (preset {preset}) is not this run's ({'; '.join(differs)}); "
                         f"start the run with the file's preset and settings")
    try:
        learner.policy.load_state_dict(state["policy"])
        update_count, env_steps = int(state["update_count"]), int(state["env_steps"])
    except (KeyError, RuntimeError) as error:
        raise _damaged(path, error) from None
    learner.update_count, learner.env_steps = update_count, env_steps
    if "learning_rate" in state and math.isclose(_configured_rate(state), learner.config.learning_rate):
        learner.learning_rate = float(state["learning_rate"])
    for group in learner.optimizer.param_groups:
        group["lr"] = learner.learning_rate
    extra = payload.get("extra")
    return extra if isinstance(extra, dict) else {}


def _configured_rate(state: dict[str, Any]) -> float:
    """The ``ppo.learning_rate`` the file's run was given (NaN where the file does not say)."""
    config = state.get("config")
    return float(config.get("learning_rate", math.nan)) if isinstance(config, dict) else math.nan


def _network(policy: PolicyConfig, bev: dict[str, Any] | None) -> dict[str, Any]:
    """What shapes a policy's weights, as a run's settings name it: the network and the BEV."""
    weights = {key: value for key, value in to_dict(policy).items() if key not in SPEED_SETTINGS}
    return {"policy": weights, "env": {"bev": bev or {}}}


def _damaged(path: str | Path, error: BaseException) -> CheckpointReadError:
    what = f"no {error.args[0]!r}" if isinstance(error, KeyError) else str(error).splitlines()[0]
    return CheckpointReadError(f"{path}: its learner state is incomplete or of another network ({what})")


POLICY_ONLY = ("policy", "update_count", "env_steps", "config")
"""What an exported checkpoint keeps of the learner's state: enough to act, evaluate and say its budget;
with the learning rate where it has one, for a run that starts from it (``start_from_policy``)."""


def export_policy(source: str | Path | bytes, out: str | Path, note: str = "", origin: str = "") -> Path:
    """Write ``source``'s policy (a checkpoint file or its bytes) to ``out`` without what only resuming
    needs (optimizer, RNG states): about a third of the file, and read by everything that drives
    (``load_policy``, evaluate, render, collect). ``note`` (e.g. how it scored) and ``origin`` (where it
    came from; default the source's path) are kept in the file's extra."""
    name, payload = read_payload(source)
    learner = payload["learner"]
    missing = [key for key in POLICY_ONLY if key not in learner]
    if missing:
        raise ValueError(f"{name}: no {', '.join(missing)} in its learner state; not a PlanRL training checkpoint")
    kept = {key: learner[key] for key in (*POLICY_ONLY, "learning_rate") if key in learner}
    exported = {**payload, "learner": kept, "rng": {},
                "extra": {**payload.get("extra", {}), "exported_from": origin or name, "note": note}}
    buffer = io.BytesIO()
    torch.save(_in_file(exported), buffer)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(out, lambda stream: stream.write(buffer.getbuffer()))
    return out




def _observation_settings(payload: dict[str, Any]) -> dict[str, Any]:
    if "observation" in payload:
        return payload["observation"]
    # Written before checkpoints recorded it: the run's own config, kept in extra, names any BEV change.
    bev = run_settings(payload.get("extra", {})).get("env", {}).get("bev")
    return {"bev": bev} if bev else {}


def run_settings(extra: dict[str, Any]) -> dict[str, Any]:
    """The run's settings a checkpoint's ``extra`` records (RUN_SETTINGS, or an earlier key); {} for none."""
    for key in (RUN_SETTINGS, *EARLIER_RUN_SETTINGS):
        if isinstance(extra.get(key), dict) and extra[key]:
            return extra[key]
    return {}


def observation_settings(source: str | Path | bytes | dict[str, Any]) -> dict[str, Any]:
    """The env settings that shape the observation the checkpoint's policy was trained on: ``{}`` for the
    paper's 192 px BEV, ``{"bev": {...}}`` otherwise (e.g. the compact preset's 96 px). Pass them to the
    env (``gymnasium.make(env_id, **settings)``) to evaluate or render the policy. ``source`` may also be a
    checkpoint already loaded with torch.load, so a reader need not load it twice."""
    return _observation_settings(source if isinstance(source, dict) else read_payload(source)[1])


def checkpoint_preset(source: str | Path | bytes) -> str:
    """The preset the checkpoint was trained with; "" for one written before presets were recorded."""
    return str(read_payload(source)[1].get("preset", ""))


def load_policy(source: str | Path | bytes, observation_space: Any, action_space: Any) -> Policy:
    """The policy alone, in eval mode, from a checkpoint file or its bytes (for evaluation, rendering and
    distillation; bytes let a reader keep exactly what it scored while the learner prunes old files)."""
    name, payload = read_payload(source)
    config = from_dict(PolicyConfig, payload["policy_config"])
    try:
        policy = Policy.build(config, observation_space, action_space)
        policy.load_state_dict(payload["learner"]["policy"])
    except (ValueError, RuntimeError) as error:
        preset = payload.get("preset") or "unrecorded"
        raise ValueError(
            f"{name}: its {config.encoder} network (preset {preset}) does not fit this env's observation "
            f"{getattr(observation_space, 'spaces', observation_space)}; build the env with the checkpoint's "
            f"observation settings {_observation_settings(payload) or '(the defaults)'} "
            f"(common.ppo.checkpoint.observation_settings). {str(error).splitlines()[0]}"
        ) from None
    return policy.eval()
