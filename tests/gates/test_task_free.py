"""gates/ holds no task knowledge: no task name, no expert import. A task's phases, geometry,
success rule, expert and sampler come from its ``ilgate.sim.tasks.Task``, so a new task needs no
edit here."""

import importlib.util
import re
from pathlib import Path

from ilgate.sim.tasks import TASKS

GATES = Path(importlib.util.find_spec("ilgate.gates").origin).parent  # found, not imported
FORBIDDEN = [re.compile(r"""["']{}["']""".format(re.escape(name))) for name in TASKS] + [
    re.compile(r"ilgate\.sim\.experts"), re.compile(r"ilgate\.sim\.tasks\.\w+ import"),
]


def test_gates_name_no_task_and_import_no_expert():
    found = [f"{path.name}:{n}: {line.strip()}" for path in sorted(GATES.glob("*.py"))
             for n, line in enumerate(path.read_text().splitlines(), 1)
             if any(p.search(line) for p in FORBIDDEN)]
    assert not found, "task knowledge in gates/ (ask the Task instead):\n" + "\n".join(found)
