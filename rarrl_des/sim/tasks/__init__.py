"""Tasks: the delivery family of the paper and its two abstract tasks."""

from .abstract import DecompositionTask, StructuredNavigationTask
from .base import Task
from .delivery import DeliveryTask, InspectionTask, NavigationTask

TASKS: dict[str, type[Task]] = {
    cls.kind: cls
    for cls in (DeliveryTask, NavigationTask, InspectionTask, DecompositionTask, StructuredNavigationTask)
}

__all__ = ["TASKS", "Task", "DeliveryTask", "NavigationTask", "InspectionTask",
           "DecompositionTask", "StructuredNavigationTask"]
