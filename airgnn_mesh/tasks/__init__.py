"""The paper's tasks (Sec. VII): source localization and multi-robot flocking."""
