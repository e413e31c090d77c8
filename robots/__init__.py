"""The shipped robots and problem files, installed as package data ``jdt_pin.robots`` (no code)."""
