"""The machine facts each invocation records: what decides a trial's float results."""

import torch

from pgbaselines.run.invocation_log import FIELDS
from pgbaselines.run.store import machine_facts


def test_machine_facts_name_the_cpu_and_torch_kernel_set():
    facts = machine_facts()
    assert FIELDS["machine"](facts)  # the report's reader keeps every one of them
    assert isinstance(facts["cpu_model"], str) and facts["cpu_model"]
    assert facts["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert facts["cpus"] >= 1
