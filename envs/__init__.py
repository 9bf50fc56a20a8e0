"""Batched multi-agent simulators (Overcooked, Pommerman) as TorchRL environments; independent of torchrl_p2r."""
