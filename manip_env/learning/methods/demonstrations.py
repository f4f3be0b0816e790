"""Planner demonstrations for the methods that learn from them: recorded once per seed, count,
noise and expert version (a Minari dataset reused while they are unchanged), or a given dataset."""

from __future__ import annotations

from pathlib import Path

from manip_env.errors import ManipEnvError


def expert_version() -> str:
    """8 hex digits naming the expert's code and settings (the policy's source and its default
    settings file): a recorded dataset is reused only while they are unchanged."""
    import hashlib

    from manip_env.policies import planner

    files = sorted(Path(planner.__file__).parent.glob("*.py")) + [Path(planner.DEFAULT_CONFIG)]
    src = b"".join(f.read_bytes() for f in files)
    return hashlib.sha256(src).hexdigest()[:8]


def demonstrations(env_id: str, control_mode: str, episodes: int, seed: int, dataset: str | None, workers: int,
                   action_noise: float, env_kwargs: dict | None = None) -> dict:
    """Transitions of ``episodes`` planner episodes (or of ``dataset``) on ``env_id`` made with
    ``env_kwargs`` (a camera env's observations hold its images)."""
    import hashlib
    import json

    import minari

    from manip_env.learning.demos import collect, transitions

    if dataset:
        local = minari.list_local_datasets()
        if dataset not in local:
            mine = sorted(d for d in local if d.startswith(env_id + "/"))
            raise ManipEnvError(f"--dataset {dataset!r} is not a local Minari dataset (nothing is downloaded); "
                                f"{env_id}'s: {mine or 'none'}; record one with manip-collect-demos")
        ds = minari.load_dataset(dataset)
        ds_env = ds.spec.env_spec.id if ds.spec.env_spec is not None else None
        if ds_env is not None and ds_env != env_id:
            raise ManipEnvError(f"dataset {dataset!r} was recorded on {ds_env}, not on --env {env_id}")
        return transitions(ds)
    # the same seeds, options and expert give the same episodes: a dataset recorded before is reused
    env_kwargs = {"observation": "full", **(env_kwargs or {})}
    extra = {k: v for k, v in env_kwargs.items() if k != "observation" or v != "full"}
    options = f"-o{hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:6]}" if extra else ""
    name = (f"{env_id}/train-demos-{control_mode.replace('_', '')}-s{seed}-n{episodes}"
            f"-noise{round(action_noise * 1000)}-e{expert_version()}{options}-v0")
    if name in minari.list_local_datasets():
        ds = minari.load_dataset(name)
    else:
        try:
            ds = collect(env_id, episodes, seed, control_mode, workers, out=name, progress=False,
                         action_noise=action_noise, **env_kwargs)
        except ValueError:  # another process wrote the same dataset meanwhile: the same episodes
            if name not in minari.list_local_datasets():
                raise
            ds = minari.load_dataset(name)
    return transitions(ds)
