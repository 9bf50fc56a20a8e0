"""model.matmul_dtype: bfloat16 products only where the hardware has bfloat16 units, float32 (said) elsewhere."""
import sys
import warnings
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_experiment import toy_config, toy_experiment  # noqa: E402

from torchrl_p2r.matmul_precision import cpu_has_bfloat16_units, resolve_matmul_dtype  # noqa: E402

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
