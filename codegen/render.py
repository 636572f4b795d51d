"""The writing of a firmware folder from its intermediate (``codegen.intermediate``).

Templates render with ``StrictUndefined`` (a missing value is an error, never an empty string)
and see only the intermediate's JSON form and the target; a plain file (no ``.j2``) is copied
as is.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jinja2

from .banner import banner_lines, finish, finish_file
from .constant_words import constant_table
from .intermediate import Intermediate, IntermediateError
from .protocol import describe_protocol, render_protocol_sources
from .safe_state import template_context as safe_state_context
from .targets import Target
from .templates import environment, templates_root

#: (template or file under firmware_templates/, output path); ``.j2`` files are rendered
CORE_FILES = (
    ("core/qmath.h", "core/qmath.h"),
    ("core/constant_words.h", "core/constant_words.h"),
    ("core/trig.h", "core/trig.h"),
    ("core/trig.c.j2", "core/trig.c"),
    ("core/ctrl_config.h.j2", "core/ctrl_config.h"),
    ("core/ctrl_constants.h.j2", "core/ctrl_constants.h"),
    ("core/ctrl.h.j2", "core/ctrl.h"),
    ("core/ctrl.c.j2", "core/ctrl.c"),
    ("core/ctrl_constant_words.c.j2", "core/ctrl_constant_words.c"),
    ("safe_state/safe_state_config.h.j2", "safe_state/safe_state_config.h"),
    ("safe_state/safe_state.h", "safe_state/safe_state.h"),
    ("safe_state/safe_state.c", "safe_state/safe_state.c"),
    *((f"retain/{name}", f"retain/{name}") for name in (
        "retain.h", "retain.c", "retain_file.h", "retain_file.c", "retain_noinit.h",
        "retain_noinit.c")),
    ("verify/verify_main.c", "verify/verify_main.c"),
    ("verify/hal_verify.h", "verify/hal_verify.h"),
    ("Makefile.j2", "Makefile"),
)


def render_firmware(description: Intermediate, target: Target, out: Path,
                    plan_digest: str | None = None) -> list[Path]:
    """Write intermediate.json, the core, the protocol, the harness, the target's HAL (its own
    files and those it shares with its family) and the Makefile, each with its banner
    (``plan_digest``: ``codegen.banner.plan_digest`` of the plan) and its macros bracketed."""
    if not isinstance(description, Intermediate):
        raise TypeError("render_firmware: expected an Intermediate (codegen.intermediate)")
    intermediate = description.to_json()
    if intermediate["m"] < 1:
        raise IntermediateError("m: the firmware needs at least one fictitious joint")
    root = templates_root()
    env = environment(root)
    context = {**intermediate, "target": target.as_json(),
               "constant_table": constant_table(intermediate),
               "safe_state": safe_state_context()}
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "intermediate.json"]
    record = {**intermediate, "target": {"name": target.name, "exe_suffix": target.exe_suffix}}
    written[0].write_text(json.dumps(record, indent=1) + "\n")
    files = list(CORE_FILES)
    if intermediate.get("adaptation") == "physical":        # the shipped mode's estimator
        files += [("core/physical/estimator.h.j2", "core/estimator.h"),
                  ("core/physical/estimator.c.j2", "core/estimator.c")]
    files += [(f"hal/{target.hal}/{name}",
                                 f"hal/{target.hal}/{name.removesuffix('.j2')}")
                                for name in target.hal_files]
    files += [(f"hal/{name}", f"hal/{name.removesuffix('.j2')}") for name in target.family_files]
    protocol = describe_protocol(intermediate["n"], intermediate["m"],
                                 endpoint_frac=intermediate["formats"]["endpoint"],
                                 torque_frac=intermediate["formats"]["torque"],
                                 identity=intermediate)
    arm = intermediate["arm"]
    for name, text in render_protocol_sources(protocol, root).items():
        path = out / "protocol" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(finish(text, name, banner_lines(arm, plan_digest, f"protocol/{name}.j2")))
        written.append(path)
    for source, destination in files:
        path = out / destination
        path.parent.mkdir(parents=True, exist_ok=True)
        if source.endswith(".j2"):
            try:
                text = env.get_template(source).render(**context)
            except jinja2.UndefinedError as exc:
                raise IntermediateError(f"{source}: {exc}") from exc
            path.write_text(text)
        else:
            shutil.copyfile(root / source, path)
        finish_file(path, source, arm, plan_digest)
        written.append(path)
    return written
