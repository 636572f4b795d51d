"""The shipped adaptive mode (``--adaptation physical``) as the firmware computes it, on either
backend (``reference.fixed.backend``)."""
