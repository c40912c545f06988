"""One observation schema: a task's `TaskSpec.schema()` is what its datasets and the checkpoints trained on
them store, what the sampler and the policy system read, and a dataset that disagrees with it is refused."""

import json

import numpy as np
import pytest
import torch
import zarr

from lcdp.datagen.dataset import Dataset
from lcdp.envs.spec import LOW_DIM, RGB, ObsSchema
from lcdp.policy.checkpoint import load_policy
from lcdp.policy.config import ConfigError, PolicyConfig
from lcdp.policy.data import WindowSource
from lcdp.policy.policy import DiffusionPolicy
from lcdp.policy.synthetic import make_dataset, synthetic_spec, task_meta
from lcdp.policy.train import train_from_argv

torch.set_num_threads(1)
SPEC = synthetic_spec(image_size=32)


def _attrs(path):
    return zarr.open_group(str(path), mode="r+", zarr_format=2).attrs


def _train(data, out, *extra):
    return train_from_argv(["--data", str(data), "--out", str(out), "--obs", "state", "--arch", "unet_film",
                            "--context", "2", "--steps", "2", "--batch-size", "4", "--warmup-steps", "1",
                            "--val-windows", "4", "--action-val-windows", "1", "--num-inference-steps", "2",
                            *extra])


def test_the_schema_of_a_task_spec():
    schema = SPEC.schema()
    assert list(schema.obs) == ["overhead_image", "wrist_image", "state", "proprio"]
    assert schema.rgb_keys == ["overhead_image", "wrist_image"] and schema.cameras == ["overhead", "wrist"]
    assert schema["overhead_image"].shape == (32, 32, 3) and schema["overhead_image"].dtype == "uint8"
    assert schema["proprio"].kind == LOW_DIM and schema.dim("proprio") == 2 and schema.dim("state") == 5
    assert schema["wrist_image"].kind == RGB and schema.action_dim == 2
    assert ObsSchema.from_dict(json.loads(json.dumps(schema.to_dict()))) == schema
    # metadata written before schemas were stored gives the same schema from its dims, cameras and image shape
    old = {k: v for k, v in SPEC.to_meta().items() if k != "schema"}
    assert ObsSchema.from_meta(old) == schema


@pytest.mark.slow
def test_dataset_and_checkpoint_store_the_tasks_schema(tmp_path):
    data = make_dataset(tmp_path / "d.zarr", n_episodes=3, length=12, image_size=32)
    assert Dataset(data).attrs["schema"] == SPEC.schema().to_dict()
    _train(data, tmp_path / "run")
    ckpt = tmp_path / "run" / "checkpoints" / "latest"
    assert json.loads((ckpt / "config.json").read_text())["schema"] == SPEC.schema().to_dict()
    assert load_policy(ckpt).schema == SPEC.schema()


@pytest.mark.slow
def test_data_and_checkpoints_without_a_stored_schema_still_load(tmp_path):
    data = make_dataset(tmp_path / "d.zarr", n_episodes=3, length=12, image_size=32)
    del _attrs(data)["schema"]  # a dataset written before the schema was stored
    _train(data, tmp_path / "run")
    ckpt = tmp_path / "run" / "checkpoints" / "latest"
    config = json.loads((ckpt / "config.json").read_text())
    assert config["schema"] == SPEC.schema().to_dict()
    del config["schema"]  # a checkpoint written before the schema was stored
    (ckpt / "config.json").write_text(json.dumps(config))
    assert load_policy(ckpt).schema == SPEC.schema()


def test_a_dataset_that_disagrees_with_its_schema_is_refused(tmp_path):
    data = make_dataset(tmp_path / "d.zarr", n_episodes=2, length=8, image_size=32, images=False)
    schema = Dataset(data).attrs["schema"]
    schema["obs"]["proprio"]["shape"] = [3]
    _attrs(data)["schema"] = schema
    with pytest.raises(ConfigError, match=r"does not match its observation schema: data/proprio frames are "
                                          r"\(2,\) float32, the schema says \(3,\)"):
        _train(data, tmp_path / "run")
    with pytest.raises(ConfigError, match="data/proprio frames are"):
        WindowSource(Dataset(data), [0], ["state", "proprio"], 2)


def test_the_policy_and_its_system_take_their_shapes_from_the_schema():
    from lcdp.policy.system import DiffusionPolicySystem

    meta = task_meta(image_size=32, proprio=3, action=4, state=6)
    policy = DiffusionPolicy(PolicyConfig(arch="unet_film", obs="state", context=2), meta).eval()
    assert policy.schema == ObsSchema.from_meta(meta) and (policy.proprio_dim, policy.action_dim) == (3, 4)
    system = DiffusionPolicySystem(policy)
    assert system.GetInputPort("state").size() == 6 and system.GetInputPort("proprio").size() == 3
    assert system.GetOutputPort("action").size() == 4
    window = {"state": np.zeros((2, 6), np.float32), "proprio": np.zeros((2, 2), np.float32)}
    with pytest.raises(ValueError, match="'proprio' has 2 entries per frame, the policy's schema says 3"):
        policy.predict_action(window)


def test_a_policy_refuses_observations_of_another_schema():
    policy = DiffusionPolicy(PolicyConfig(arch="unet_film", obs="state", context=2), task_meta(image_size=32))
    policy.check_fits(synthetic_spec(image_size=64).schema(), "a scene")  # cameras a state policy never reads
    with pytest.raises(ValueError, match=r"does not fit a scene: proprio: the policy reads low_dim \(2,\) float32, "
                                         r"a scene gives low_dim \(3,\) float32; action: the policy outputs \(2,\)"):
        policy.check_fits(synthetic_spec(proprio=3, action=3).schema(), "a scene")
