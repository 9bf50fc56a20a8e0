"""model.matmul_dtype: bfloat16 products only where the hardware has bfloat16 units, float32 (said) elsewhere."""
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_experiment import toy_config, toy_experiment  # noqa: E402

from torchrl_p2r.config import compose  # noqa: E402
from torchrl_p2r.experiment import build_experiment  # noqa: E402
from torchrl_p2r.matmul_precision import cpu_has_bfloat16_units, cpu_summary, resolve_matmul_dtype  # noqa: E402

AVX2 = {"cpu_name": "AMD EPYC", "avx2": True, "avx512_bf16": False, "amx_bf16": False}
SAPPHIRE_RAPIDS = {"cpu_name": "Intel Xeon", "avx2": True, "avx512_bf16": True, "amx_bf16": True}
COOPER_LAKE = {"cpu_name": "Intel Xeon", "avx2": True, "avx512_bf16": True, "amx_bf16": False}


def test_bfloat16_is_kept_on_a_cpu_with_bfloat16_units():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning either
        assert resolve_matmul_dtype("bfloat16", "cpu", SAPPHIRE_RAPIDS) == torch.bfloat16
        assert resolve_matmul_dtype("bfloat16", "cpu", COOPER_LAKE) == torch.bfloat16
    assert cpu_has_bfloat16_units(SAPPHIRE_RAPIDS) and not cpu_has_bfloat16_units(AVX2)


def test_bfloat16_becomes_float32_with_a_warning_naming_the_cpu_without_units():
    with pytest.warns(UserWarning, match=r"model.matmul_dtype=bfloat16: the CPU 'AMD EPYC' has no bfloat16 units.*float32"):
        assert resolve_matmul_dtype("bfloat16", "cpu", AVX2) == torch.float32


def test_float32_is_float32_everywhere_and_a_bad_name_is_an_error():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_matmul_dtype("float32", "cpu", AVX2) == torch.float32
    with pytest.raises(ValueError, match=r"model.matmul_dtype='float16' is not allowed; choose one of float32, bfloat16"):
        resolve_matmul_dtype("float16", "cpu", AVX2)


def test_the_experiment_multiplies_in_what_this_machine_resolves_to(tmp_path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exp = toy_experiment(toy_config("model.matmul_dtype=bfloat16", method="none"), tmp_path)
    expected = torch.bfloat16 if cpu_has_bfloat16_units() else torch.float32
    assert exp.population.actor.module[0].module.net.matmul_dtype == expected
    assert exp.population.critic.module.net.matmul_dtype == expected
    assert any("has no bfloat16 units" in str(w.message) for w in caught) == (expected == torch.float32)


def test_ppo_minibatches_recompute_the_collected_log_probs_exactly_at_the_recipe_defaults(tmp_path):
    """The first epoch's ratio is exactly 1 on PPO's own minibatches too (other rows than at collection): on an
    AVX2 CPU that needs MKL's strict reproducibility mode, which importing the package sets (torchrl_p2r/__init__)."""
    cfg = compose(["method=none"])
    cfg.frames = cfg.num_envs * cfg.steps_per_batch
    exp = build_experiment(cfg, tmp_path)
    collector = exp._make_collector(cfg.frames)
    batch = next(collector).reshape(cfg.num_envs, -1)
    collector.shutdown()
    exp.iteration = 1
    data = exp._ppo_data(batch)
    size = data.rows_per_policy // cfg.ppo.minibatches
    order = torch.randperm(data.rows_per_policy, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for m in range(cfg.ppo.minibatches):
            index = order[m * size:(m + 1) * size]
            assert torch.equal(exp.loss.action_log_probs(data, index), data.log_prob.index_select(1, index))


def test_importing_the_package_asks_mkl_for_strict_reproducibility_unless_the_user_chose():
    code = "import os, torchrl_p2r; print(os.environ['MKL_CBWR'])"
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip() == "AUTO,STRICT"
    env["MKL_CBWR"] = "COMPATIBLE"
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip() == "COMPATIBLE"


def test_the_benchmarks_cpu_line_names_the_cpu_its_vector_unit_and_whether_it_has_bfloat16_units():
    caps = torch.cpu.get_capabilities()
    line = cpu_summary()
    assert line.startswith(f"{caps['cpu_name']}, {torch.backends.cpu.get_cpu_capability()}, ")
    assert line.endswith("no bfloat16 units") != cpu_has_bfloat16_units()
