"""Generate C99 firmware from an arm spec and a scaling plan (see README "Code generation")."""

from . import plan_cache

plan_cache.install()
