"""Simulators of the built-in domains; importing the package registers them with Gymnasium."""

from ichain_cli.sim.registry import register_builtins

register_builtins()
