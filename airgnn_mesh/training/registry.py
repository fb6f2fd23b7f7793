"""The tasks the loop trains, by name (``config.TASKS`` names the same tasks)."""

from __future__ import annotations

from ..config import TASKS, ConfigError
from .flocking import FlockingTask
from .own_data import OwnDataTask
from .source_localization import SourceLocalizationTask
from .task import Task

TASK_CLASSES: dict[str, type[Task]] = {t.name: t for t in (SourceLocalizationTask, FlockingTask, OwnDataTask)}
assert set(TASK_CLASSES) == set(TASKS), "a task without its training"


def task_class(name: str) -> type[Task]:
    """The :class:`Task` of ``name``; ConfigError for an unknown task."""
    try:
        return TASK_CLASSES[name]
    except KeyError:
        raise ConfigError(f"task must be one of {TASKS}, got {name!r}") from None
