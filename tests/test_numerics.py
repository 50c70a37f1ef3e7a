"""Subnormal floats flushed to zero (in the thread, its OpenMP team and the threads it starts),
device and precision checks."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import pytest
import torch

from scl_framework.core import numerics
from scl_framework.core.errors import UserError

TINY = 1e-20  # TINY * TINY = 1e-40: subnormal in float32 (the smallest normal is 1.18e-38)


def subnormal_product() -> float:
    return float(torch.tensor([TINY]) * torch.tensor([TINY]))


SUPPORTED = torch.set_flush_denormal(False)  # also: nothing flushed when the tests start
WHY = "this CPU cannot flush subnormals (torch.set_flush_denormal returns False: not x86 with SSE3)"
needs_flush = pytest.mark.skipif(not SUPPORTED, reason=WHY)


@needs_flush
def test_a_subnormal_product_is_zero_in_the_block_and_the_flag_is_put_back():
    assert subnormal_product() != 0.0 and not numerics.flushing()
    with numerics.subnormals_flushed() as flushed:
        assert flushed and numerics.flushing()
        assert subnormal_product() == 0.0
        smallest = torch.tensor([1], dtype=torch.int32).view(torch.float32)  # 1.4e-45, as a checkpoint stores it
        assert float(smallest * 1e30) == 0.0  # a subnormal operand reads as zero (else 1.4e-15)
        with numerics.subnormals_flushed():  # nested: the outer block's flag stays
            pass
        assert subnormal_product() == 0.0
    assert subnormal_product() != 0.0 and not numerics.flushing()  # the caller's floats are its own again


@needs_flush
def test_a_thread_started_in_the_block_inherits_the_flag():
    seen = []
    with numerics.subnormals_flushed():
        thread = threading.Thread(target=lambda: seen.append(subnormal_product()))
        thread.start()
        thread.join()
    assert seen == [0.0]


@needs_flush
def test_the_trainer_flushes_while_it_adapts_and_evaluates_only():
    from tensordict import TensorDict

    from scl_framework.core import schema
    from scl_framework.core.config import TrainConfig
    from scl_framework.core.types import TaskInfo
    from scl_framework.learning.factories import plugin_manager
    from scl_framework.learning.hookspecs import hookimpl
    from scl_framework.learning.trainer import Trainer
    from scl_framework.predictors.lstm import VelocityLSTM

    class Probe:
        def __init__(self):
            self.flushed = []

        @hookimpl
        def scl_after_batch(self):
            self.flushed.append(numerics.flushing())

        @hookimpl
        def scl_evaluation(self):
            self.flushed.append(numerics.flushing())

    g = torch.Generator().manual_seed(0)
    data = TensorDict({schema.OBS_VEL: torch.randn(8, 3, 2, generator=g),
                       schema.TARGET_VEL: torch.randn(8, 3, 2, 2, generator=g)}, batch_size=[8])
    probe = Probe()
    trainer = Trainer(VelocityLSTM(hidden=4, horizon=2), plugin_manager([probe]).hook,
                      TrainConfig(steps=2, batch_size=4, eval_every=1))
    trainer.adapt(TaskInfo(0, "t", 1, steps=2), data, {"t": data})
    assert probe.flushed == [True, True, True, True]  # step, evaluation, step, evaluation after the task
    assert not numerics.flushing()


@pytest.mark.parametrize("how", ["for good", "in a block"])
def test_the_openmp_threads_that_ran_before_get_the_flag_too(how):
    """torch's intra-op threads started before the flush keep their own register unless it is set in them."""
    script = textwrap.dedent(f"""
        import torch
        from scl_framework.core import numerics
        torch.set_num_threads(2)
        x = torch.full((1_000_000,), 1e-20)
        assert int(((x * x) != 0).sum()) == x.numel()   # the pool exists, nothing flushed yet
        if {how == "for good"}:
            if not numerics.flush_subnormals():
                print("unsupported"); raise SystemExit
            print(int(((x * x) != 0).sum()))             # every chunk, whichever thread computed it
        else:
            with numerics.subnormals_flushed() as flushed:
                if not flushed:
                    print("unsupported"); raise SystemExit
                print(int(((x * x) != 0).sum()))
            assert int(((x * x) != 0).sum()) == x.numel()  # put back in every thread
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    if out.stdout.strip() == "unsupported":
        pytest.skip(WHY)
    if "OpenMP" not in torch.__config__.parallel_info():
        pytest.skip("torch's intra-op threads are not OpenMP's here")
    assert out.stdout.strip() == "0"


def test_devices_that_exist_and_those_that_do_not(monkeypatch):
    assert numerics.check_device(None) == torch.device("cpu")
    assert numerics.check_device("cpu") == torch.device("cpu")
    for name, words in (("gpu0", "unknown device 'gpu0'"), ("meta", "cannot run a model")):
        with pytest.raises(UserError, match=words):
            numerics.check_device(name)
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match="device 'cuda' is not available") as error:
            numerics.check_device("cuda")
        assert "\n" not in str(error.value)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # a machine with one GPU
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert numerics.check_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(UserError, match="'cuda:3' does not exist: this machine has 1 CUDA device"):
        numerics.check_device("cuda:3")


def test_precisions(monkeypatch):
    assert numerics.check_precision(None, "cpu") == "fp32"
    with pytest.raises(UserError, match="unknown precision 'fp16'; known: fp32, bf16"):
        numerics.check_precision("fp16", "cpu")
    monkeypatch.setattr(numerics, "cpu_flags", lambda: {"avx2", "avx512f"})  # no bf16 instructions
    with pytest.raises(UserError, match="--precision bf16 is not supported on cpu: .*AMX") as error:
        numerics.check_precision("bf16", "cpu")
    assert "\n" not in str(error.value)
    monkeypatch.setattr(numerics, "cpu_flags", lambda: {"avx512f", "amx_bf16"})
    assert numerics.check_precision("bf16", "cpu") == "bf16"


def test_autocast_is_bf16_or_nothing():
    a = torch.randn(4, 4)
    with numerics.autocast("cpu", "fp32"):
        assert (a @ a).dtype == torch.float32
    with numerics.autocast(torch.device("cpu"), "bf16"):
        assert (a @ a).dtype == torch.bfloat16
