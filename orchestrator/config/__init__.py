"""Configuration: a scenario file read and checked once into typed settings (the solvers' own dataclasses)."""
