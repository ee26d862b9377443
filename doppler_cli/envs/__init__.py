"""Domains: Maze2d (MuJoCo), PushT (pymunk), quadruped (MuJoCo); see registry.make."""
