"""Errors the core raises for bad input. The CLI turns them into one readable line."""


class ScenarioError(ValueError):
    """A scenario (file or dict) is invalid: names the field and what is allowed."""

    def __init__(self, field, message):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class ConvergenceError(RuntimeError):
    """A numerical solve (the NE) did not converge."""
