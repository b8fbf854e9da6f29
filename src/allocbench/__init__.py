"""allocbench: closed-loop benchmark of thrust allocators for over-actuated underwater vehicles."""

__version__ = "0.1.0"
