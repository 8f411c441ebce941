"""Hydra configs of marl_restore (package data). Importing it registers the typed schema."""

from marl_restore.config import register

register()
