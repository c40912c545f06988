"""lcdp.policy: diffusion policies for long contexts (encoders, denoisers, training, checkpoints).

Public API (imported lazily, so `import lcdp.policy` stays cheap):

    load_policy(ckpt_path, *, device="cpu", expect_task=None, expect_arch=None, expect_obs=None) -> DiffusionPolicy
    DiffusionPolicy.encode_frame(obs) -> Tensor (..., frame_dim)
    DiffusionPolicy.predict_from_embeddings(embeddings, *, generator=None, noise=None, num_inference_steps=None) -> chunk
    DiffusionPolicy.predict_action(obs_window, *, generator=None, noise=None, num_inference_steps=None) -> chunk
    DiffusionPolicy.executable(chunk, m=None, n=None) / action_start(m) / chunk_length(m)
    list_checkpoints(path) -> [checkpoint folder]     (one checkpoint, or every one a run kept)
    PolicyConfig.window(m) -> Window                   (frame / action offsets, chunk length, action start)
    PolicyConfig.past_setting -> Past                  ("full" / "short:K" parsed; .horizon(T_o) -> T_p^past)
    DiffusionPolicy.schema -> ObsSchema                (lcdp.envs.spec: observation keys, shapes, kinds, action width)
    MAX_CONTEXT (92): the longest context, in training and in the LeafSystem's ring buffer
    PolicyConfig, TrainConfig, RunConfig (config.py), CheckpointError (checkpoint.py)

`lcdp train` is `lcdp.policy.train` (add_arguments / run); its flags are generated from the config
fields (flags.py). `RunConfig.write_yaml(path)` writes a file `lcdp train --config` reads.

Words used across policy/: a task's *name* is a string (`--task`, `TrainConfig.task`); *task* in a
policy (`DiffusionPolicy.task`, a checkpoint's `task`) is the task metadata, the dict a dataset's
attributes hold (`TaskSpec.to_meta()`); a `TaskSpec` is the scene's description of it and a `TaskDef`
the registry's entry (lcdp.envs); the *schema* is its `ObsSchema` (envs/spec.py: the observation keys'
shapes, dtypes and kinds and the action width), which the sampler, the policy and its LeafSystem read.
*past* is the setting "full" / "short:K" (`Past`, window.py); T_p^past (`past_horizon`) the number it
gives for a context; *m* a window's context length, T_o (`context`) the longest.
"""

_EXPORTS = {
    "load_policy": "checkpoint", "list_checkpoints": "checkpoint", "CheckpointError": "checkpoint",
    "DiffusionPolicy": "policy", "Window": "window", "Past": "window", "MAX_CONTEXT": "config",
    "PolicyConfig": "config", "TrainConfig": "config", "RunConfig": "config", "ConfigError": "config",
}


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = list(_EXPORTS)
