"""Robustness campaigns: a TOML file of plant perturbations -> cases -> results.jsonl -> summary.

A campaign runs closed loops against plants that differ from the controller's model in ways the
controller does not know (payload at the tip, Ks scale, fictitious damping Kd, sensor noise and
quantisation), drawn Monte Carlo from the campaign's seed. This package is the campaign model:

- ``load_campaign`` / ``parse_campaign``: validate the TOML; errors name the file and the field
  (``campaign.toml: sweep.payload.max: must be >= min (1), got 0.5``);
- ``Campaign.cases``: the expansion, deterministic given the seed: sample i draws every swept
  parameter from its own stream (seed, i, parameter), so adding samples or parameters leaves the
  other draws unchanged; every case has a stable id hashed from what it runs;
- ``execute``: the cases not yet in ``DIR/results.jsonl`` on a local process pool (default) or an
  existing Dask cluster; each result is appended as one flushed JSON line as soon as it
  finishes; an exception becomes an ``error`` record with its traceback summary; Ctrl-C stops
  submitting and keeps what finished;
- ``summarize`` / ``format_summary`` / ``plot_summary``: counts and metric distributions per
  group (kind and variant, e.g. ``float/adaptive``), ``DIR/summary.json``, the printed table
  and ``DIR/summary.png``.

Case kinds are a registry (``KINDS``, ``register_kind``): ``float`` (the float controllers) and
``fixed`` (the fixed-point program with the campaign's scaling plan) are defined here; another
module adds a kind (HIL, fault injection) by calling ``register_kind`` at import and naming that
module in the campaign's ``plugins`` (``hil.bus_campaign`` adds ``hil`` and ``faults``). A kind
brings its config table, its variants per sample, a once-per-campaign ``prepare`` (run in the
parent; its result is passed to every case), the function that runs one case in a worker,
extra summary columns (optionally ``must_be`` checks, e.g. frames lost by the tester must be
0) and whether its cases need a CAN bus (``needs_bus``: the command then runs the campaign where
the bus is).

The package, one module a job (``from hil.campaign import ...`` reaches every public name):

| module | its one job |
|---|---|
| ``fields`` | ``CampaignError`` and the checks of a file's fields (``number``, ``integer``, ...) |
| ``params`` | the swept plant parameters and their distributions |
| ``kinds`` | the registry of case kinds: ``Kind``, ``Case``, ``Column``, ``register_kind`` |
| ``spec`` | the campaign file: ``load_campaign``, ``parse_campaign``, ``Campaign.cases`` |
| ``closed_loop`` | the ``float`` and ``fixed`` kinds: one closed loop on the perturbed plant |
| ``reuse`` | what a worker keeps across cases: the path's samples, the composite's path model |
| ``columns`` | summary column computes and the base columns |
| ``store`` | ``DIR/results.jsonl`` (``ResultStore``) and the campaign's file names |
| ``executor`` | ``execute``: local pool or Dask, resume, errors as records, Ctrl-C |
| ``summary`` | ``summarize``, ``write_summary``, ``format_summary``, ``plot_summary`` |
| ``bench`` | ``bench_campaign``: cases per second, pool against Dask |

Numbers and digests shared with other modules: ``hil.values``.
"""

from __future__ import annotations

from .bench import bench_campaign
from .closed_loop import (
    PLAN_KEYS,
    campaign_plan,
    case_scenario,
    closed_loop_fields,
    firmware_folder,
    fixed_fields,
    parse_plan_config,
    plant_arm,
    prepare_fixed,
    run_against_plant,
    run_fixed_case,
    run_fixed_case_python,
    run_float_case,
)
from .columns import BASE_COLUMNS, count_by, count_status, reduce_field, sum_field
from .executor import (
    TRACEBACK_CHARS,
    RunReport,
    cases_to_run,
    code_fingerprint,
    error_fields,
    execute,
    pending_cases,
    prepare_kinds,
    run_case,
    write_campaign_file,
)
from .fields import CampaignError, integer, number, string_list
from .kinds import KINDS, TOP_KEYS, Case, Column, Kind, needs_bus, register_kind
from .params import (
    DISTRIBUTIONS,
    SWEEP_PARAMS,
    Distribution,
    ParamSpec,
    draw_stream,
    parse_distribution,
)
from .spec import ENDPOINT_METRIC, PAPER_METRICS, Campaign, load_campaign, parse_campaign
from .store import CAMPAIGN_FILE, PLOT_FILE, RESULTS_FILE, STATUSES, SUMMARY_FILE, ResultStore
from .summary import (
    LIST_LIMIT,
    distribution,
    format_summary,
    group_name,
    plot_summary,
    summarize,
    write_summary,
)

__all__ = [
    "CampaignError",
    "integer",
    "number",
    "string_list",
    "DISTRIBUTIONS",
    "SWEEP_PARAMS",
    "Distribution",
    "ParamSpec",
    "draw_stream",
    "parse_distribution",
    "KINDS",
    "TOP_KEYS",
    "Case",
    "Column",
    "Kind",
    "needs_bus",
    "register_kind",
    "ENDPOINT_METRIC",
    "PAPER_METRICS",
    "Campaign",
    "load_campaign",
    "parse_campaign",
    "PLAN_KEYS",
    "campaign_plan",
    "case_scenario",
    "closed_loop_fields",
    "firmware_folder",
    "fixed_fields",
    "parse_plan_config",
    "plant_arm",
    "prepare_fixed",
    "run_against_plant",
    "run_fixed_case",
    "run_fixed_case_python",
    "run_float_case",
    "BASE_COLUMNS",
    "count_by",
    "count_status",
    "reduce_field",
    "sum_field",
    "CAMPAIGN_FILE",
    "PLOT_FILE",
    "RESULTS_FILE",
    "STATUSES",
    "SUMMARY_FILE",
    "ResultStore",
    "TRACEBACK_CHARS",
    "RunReport",
    "cases_to_run",
    "code_fingerprint",
    "error_fields",
    "execute",
    "pending_cases",
    "prepare_kinds",
    "run_case",
    "write_campaign_file",
    "LIST_LIMIT",
    "distribution",
    "format_summary",
    "group_name",
    "plot_summary",
    "summarize",
    "write_summary",
    "bench_campaign",
]
