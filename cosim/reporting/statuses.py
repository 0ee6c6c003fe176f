"""How a run ended, in words: its status ('timeout', 'out of memory', ...) as the verb of a sentence."""

from __future__ import annotations

# 'the run ...' / 'the trial ...': every status a run or trial can end with (master.RunResult, supervisor.DIED).
ENDED = {"ok": "completed", "discard": "ended with a Discard", "error": "ended in error",
         "interrupted": "was interrupted", "crashed": "crashed", "timeout": "timed out",
         "out of memory": "ran out of memory", "terminated": "was terminated"}


def ended(status: str) -> str:
    """A status as the verb of 'the run ...': 'timed out', 'ran out of memory'; one it does not know, as it is."""
    return ENDED.get(status, f"ended ({status})")
