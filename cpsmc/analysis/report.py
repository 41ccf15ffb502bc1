"""Sweep reports: tables mirroring the paper's, a check of its claims, figures.

Everything is rebuilt from the files of a sweep directory (each job's
``metrics.json`` and ``run.mcap``), so a report can be remade without
re-running:

    python -m cpsmc.report multirun/2026-12-13/10-00-00

Hydra calls :class:`SweepReportCallback` at the end of every multirun.
Outputs in the sweep directory: ``table.md``, ``table.csv``, ``claims.md``
and ``fig_<scenario>.png`` (θ, θ̇, y, ẏ, normalised u, σ, α per controller:
the counterparts of the paper's Figs. 3-9).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import sys
from importlib import resources
from pathlib import Path
from typing import Any, Optional

import numpy as np
from hydra.experimental.callback import Callback

from cpsmc.common.errors import first_line
from cpsmc.common.registry import Registry
from cpsmc.core.scenarios import scenario_of
from cpsmc.core.surface import format_poles
from cpsmc.io.mcapread import read_json_topics

#: experiment name → the writer of that study's sweep outputs, ``write(sweep_dir, jobs)``
#: (a dict of what it wrote). Studies register under the entry-point group
#: ``cpsmc.studies`` (cpsmc's own among them), named by their experiment: the report
#: imports none of them. A writer may carry ``job_metrics(experiment) -> dict``: keys
#: each job of its experiment adds to metrics.json when it runs (what the writer would
#: otherwise compute from an engine; :func:`study_job_metrics`).
STUDIES = Registry("study", "cpsmc.studies", key=lambda fn: fn.__name__, lazy=True)


def study_job_metrics(exp) -> dict:
    """The keys the study of ``exp``'s experiment adds to its job's metrics.json ({} if none)."""
    name = exp.config.experiment_name
    if not name or name not in STUDIES:
        return {}
    per_job = getattr(STUDIES.get(name), "job_metrics", None)
    return per_job(exp) if per_job is not None else {}

log = logging.getLogger(__name__)

SCENARIO_ORDER = ["nominal", "uncertainty", "disturbance"]
METRIC_KEYS = ("ise", "iae", "energy")


def paper_tables() -> dict:
    """The paper's Tables 1 and 2 (``cpsmc/data/paper.json``, the one copy)."""
    return json.loads(resources.files("cpsmc").joinpath("data/paper.json").read_text())


# --- collecting jobs ---------------------------------------------------------------
def _read_yaml(path: Path, resolve: bool = True) -> Any:
    """A saved config, resolved (unless ``resolve`` is false). Parsed by libyaml
    where PyYAML has it (a report reads every job's config, and OmegaConf's
    pure-Python parse is slow), with OmegaConf's loader as the fallback and
    for the interpolations."""
    import yaml
    from omegaconf import OmegaConf

    text = Path(path).read_text()
    loader = getattr(yaml, "CSafeLoader", None)
    if loader is None:
        return OmegaConf.to_container(OmegaConf.create(text), resolve=resolve)
    data = yaml.load(text, Loader=loader)
    return OmegaConf.to_container(OmegaConf.create(data), resolve=True) if resolve and "${" in text else data


def _labels(hydra_cfg: Path) -> dict:
    """controller, scenario, plant, model of a job, from its .hydra/config.yaml ({} if unreadable)."""
    try:
        cfg = _read_yaml(hydra_cfg)
        return {"controller": cfg["controller"]["name"], "scenario": cfg["scenario"]["name"],
                "plant": cfg["plant"].get("backend"), "model": cfg["plant"].get("model")}
    except Exception:
        return {}


def collect(sweep_dir: Path) -> list[dict]:
    """One record per job directory (:func:`job_record`), in the tables' order."""
    # A group override such as hal/fault=x puts a "/" into Hydra's job dir name:
    # job dirs may sit one level deeper.
    candidates = {p.parent for p in Path(sweep_dir).glob("*/metrics.json")}
    candidates |= {p.parent for p in Path(sweep_dir).glob("*/*/metrics.json")}
    candidates |= {p.parent.parent for p in Path(sweep_dir).glob("*/.hydra/config.yaml")}
    candidates |= {p.parent.parent for p in Path(sweep_dir).glob("*/*/.hydra/config.yaml")}
    jobs = [job for job in (job_record(d) for d in sorted(candidates)) if job is not None]
    return sorted(jobs, key=job_order())


#: The metrics a report computes with: a number (or null) each, where a job has them.
NUMBER_METRICS = (*METRIC_KEYS, "settling_time_s", "chattering", "fell_at_s", "energy_normalized",
                  "time_to_safe_stop_s", "sigma_ss", "stayed_up")
#: ... and the ones it prints as names: a string each.
TEXT_METRICS = ("status", "controller", "scenario", "surface")


def _check_metrics(metrics: dict) -> None:
    """ValueError naming the first metric whose value the report cannot use."""
    for key in NUMBER_METRICS:
        value = metrics.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ValueError(f"{key} is {value!r}, not a number")
    for key in TEXT_METRICS:
        if key in metrics and not isinstance(metrics[key], str):
            raise ValueError(f"{key} is {metrics[key]!r}, not a name")


def job_record(job_dir: Path) -> Optional[dict]:
    """A job's metrics (or a 'crashed' status when the job left none) and
    where its files are; None for a directory that is no job's."""
    metrics_path = job_dir / "metrics.json"
    hydra_cfg = job_dir / ".hydra" / "config.yaml"
    if not metrics_path.exists() and not hydra_cfg.exists():
        return None
    metrics = None
    if metrics_path.exists():
        try:
            metrics = json.loads(metrics_path.read_text())
            if not isinstance(metrics, dict) or "status" not in metrics:
                raise ValueError("not a metrics object")
            _check_metrics(metrics)
        except (ValueError, UnicodeDecodeError) as exc:
            metrics = {"status": "unreadable", "error": f"{metrics_path}: {str(exc)[:80]}"}
            metrics.update(_labels(hydra_cfg))
    if metrics is None:
        metrics = {"status": "crashed", **_labels(hydra_cfg)}
    metrics["job_dir"] = str(job_dir)
    metrics.setdefault("surface", "preset")
    if hydra_cfg.exists():
        try:
            cfg = _read_yaml(hydra_cfg)
            if not isinstance(cfg, dict) or not isinstance(cfg.get("controller"), dict):
                raise ValueError("not a job's config")
        except Exception as exc:  # this job is unreadable; the others are reported
            metrics.update({"status": "unreadable", "error": f"{hydra_cfg}: {first_line(exc)}", "_config": {}})
            return metrics
        metrics["surface"] = cfg["controller"].get("surface", "preset")
        metrics["experiment_name"] = cfg.get("experiment_name")
        metrics["_config"] = flatten(cfg)  # what job_config returns, read once
    return metrics


def job_order():
    """The sort key of job records: preset surfaces first, then controllers
    (cpsmc's own, then plug-ins), scenarios, directories."""
    from cpsmc.controllers import CONTROLLERS

    controller_order = CONTROLLERS.names()

    def order(job):
        c, s = job.get("controller"), job.get("scenario")
        return (job.get("surface") != "preset",
                controller_order.index(c) if c in controller_order else len(controller_order),
                SCENARIO_ORDER.index(s) if s in SCENARIO_ORDER else 99, job["job_dir"])

    return order


def flatten(node: Any, prefix: str = "") -> dict:
    """A nested config or metrics dict as {dotted.key: value}; lists stay values."""
    out: dict = {}
    if isinstance(node, dict):
        for key, value in node.items():
            out.update(flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: node}


def job_config(job: dict) -> dict:
    """The resolved config of a job, flattened ({} when it has none); read
    once, kept on the job record (``_config``) for the next caller."""
    if "_config" not in job:
        path = Path(job["job_dir"]) / ".hydra" / "config.yaml"
        try:
            job["_config"] = flatten(_read_yaml(path))
        except Exception:
            job["_config"] = {}
    return job["_config"]


def varied_keys(configs: list[dict]) -> list[str]:
    """The config keys whose value differs between jobs, in config order."""
    keys: dict = {}
    for cfg in configs:
        for key in cfg:
            keys.setdefault(key, None)
    return [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1]


def which_table(jobs: list[dict]) -> Optional[str]:
    """Which paper table the sweep mirrors: table1 (analytic, printed model),
    table2 (rigid-body plant), or None."""
    names = {j.get("experiment_name") for j in jobs}
    for name in ("table1", "table2"):
        if name in names:
            return name
    plants = {(j.get("plant"), j.get("model")) for j in jobs}
    if plants == {("ode", "paper")}:
        return "table1"
    if plants and all(p == "pymunk" for p, _ in plants):
        return "table2"
    return None


def _paper_row(table: Optional[dict], job: dict) -> Optional[dict]:
    if table is None:
        return None
    for row in table["rows"]:
        if row["controller"] == job.get("controller") and row["scenario"] == job.get("scenario"):
            return row
    return None


def _ratio(ours, paper) -> Optional[float]:
    if ours is None or paper in (None, 0):
        return None
    return ours / paper


def identified() -> Optional[dict]:
    """What ``python -m cpsmc.identify --install`` found (cpsmc/data/identified.json), or None."""
    path = resources.files("cpsmc").joinpath("data/identified.json")
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, ValueError):
        return None


def _identified_energy_ratio(found: Optional[dict], job: dict) -> Optional[float]:
    """The identified energy ratio of a Table 1 row: only for a run the
    identification ran itself (same controller, scenario and energy to 1e-9),
    so the candidate's value it computed from that run's log is this run's."""
    chosen = (found or {}).get("energy", {}).get("chosen")
    key = f"{job.get('controller')}/{job.get('scenario')}"
    default = (found or {}).get("default_rows", {}).get(key)
    if not chosen or not default or job.get("energy") is None or job.get("surface", "preset") != "preset":
        return None
    if not math.isclose(job["energy"], default["energy"], rel_tol=1e-9):
        return None
    return chosen["ratio"].get(key)


def table_rows(jobs: list[dict], table_name: Optional[str]) -> list[dict]:
    """Rows of the comparison table: ours, the paper's, and ours/paper."""
    table = paper_tables().get(table_name) if table_name else None
    found = identified() if table_name == "table1" else None
    rows = []
    for job in jobs:
        paper = _paper_row(table, job)
        row = {
            "controller": job.get("controller"),
            "scenario": job.get("scenario"),
            "surface": job.get("surface", "preset"),
            "status": job["status"],
        }
        for key in METRIC_KEYS:
            ours = job.get(key)
            ref = None
            if paper is not None:
                ref = paper[key] * (table["energy_multiplier"] if key == "energy" else 1.0)
            row[key] = ours
            row[f"{key}_paper"] = ref
            row[f"{key}_ratio"] = _ratio(ours, ref)
        if found is not None:
            row["energy_ratio_identified"] = _identified_energy_ratio(found, job)
        row["energy_normalized"] = job.get("energy_normalized")
        row["settling_time_s"] = job.get("settling_time_s")
        row["chattering"] = job.get("chattering")
        for key in ("sigma_ss", "dsigma_ss", "chatter_freq_hz", "chatter_amp_N", "hf_power_fraction",
                    "sigma_crossings_per_s"):  # cpsmc.core.metrics' chattering table
            row[key] = job.get(key)
        row["fell_at_s"] = job.get("fell_at_s")
        row["error"] = job.get("error")
        row["c"] = job.get("c")
        row["sliding_poles"] = job.get("sliding_poles")
        row["job_dir"] = Path(job["job_dir"]).name
        row["_reused"] = bool(job.get("reused_from"))
        row["_chatter_hz"] = job.get("chatter_sample_hz")  # table.md marks it; not a column of table.csv
        rows.append(row)
    # The config values that vary across the sweep, one column each (dotted keys).
    configs = [job_config(job) for job in jobs]
    for row, cfg in zip(rows, configs):
        for key in varied_keys(configs):
            row.setdefault(key, cfg.get(key))
    return rows


def _fmt(value, spec=".4g") -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return format(value, spec)
    return str(value)


SURFACE_NOTES = {
    "preset": "On the paper model this is the paper's c; on an upright model it is the paper's c "
              "carried over with the same sliding poles (docs/paper.md §3)",
    "as_printed": "The paper's c unchanged: not Hurwitz on an upright pendulum, run anyway to show "
                  "what happens",
}


def write_tables(sweep_dir: Path, rows: list[dict], table_name: Optional[str],
                 normalization: Optional[str], banner: str = "") -> None:
    sweep_dir = Path(sweep_dir)
    fields = list(dict.fromkeys(k for r in rows for k in r if not k.startswith("_"))) if rows \
        else ["controller", "scenario", "status"]
    with open(sweep_dir / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in row.items() if not k.startswith("_")})
    table = paper_tables().get(table_name) if table_name else None
    lines = []
    title = table["caption"] if table else "Sweep results"
    lines.append(f"# {title}: ours beside the paper's\n")
    if banner:
        lines.append(banner + "\n")
    with_identified = any(r.get("energy_ratio_identified") is not None for r in rows)
    head = ["controller", "scenario", "status", "ISE", "ISE paper", "ratio", "IAE", "IAE paper",
            "ratio", "energy (N²s)", "energy paper", "ratio", *(["ratio, identified"] if with_identified else []),
            "energy norm.", "settling (s)", "chattering (N/s)", "σ_ss (m/s)", "chatter f (Hz)", "u > 50 Hz"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for r in rows:
        label = r["controller"] if r["surface"] == "preset" else f"{r['controller']} ({r['surface']})"
        if r.get("_reused"):
            label += " ↺"
        status = r["status"] if r["fell_at_s"] is None else f"{r['status']} at {r['fell_at_s']:.3g} s"
        if r.get("error"):
            status = f"{r['status']}: {r['error']}"  # error: ..., unreadable: ...
        cells = [_fmt(label), _fmt(r["scenario"]), status,
                 _fmt(r["ise"]), _fmt(r["ise_paper"]), _fmt(r["ise_ratio"], ".3f"),
                 _fmt(r["iae"]), _fmt(r["iae_paper"]), _fmt(r["iae_ratio"], ".3f"),
                 _fmt(r["energy"]), _fmt(r["energy_paper"]), _fmt(r["energy_ratio"], ".3f"),
                 *([_fmt(r.get("energy_ratio_identified"), ".3f")] if with_identified else []),
                 _fmt(r["energy_normalized"]), _fmt(r["settling_time_s"], ".3f"),
                 _fmt(r["chattering"], ".3g"), _fmt(r["sigma_ss"], ".3g"), _fmt(r["chatter_freq_hz"], ".4g"),
                 _fmt(r["hf_power_fraction"], ".2f")]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    reused = sum(1 for r in rows if r.get("_reused"))
    if reused:
        lines.append(f"↺ reused from the results store (sweep.reuse=true): {reused} of {len(rows)} rows; "
                     "their metrics.json names the entry (reused_from).\n")
    rates = sorted({f"{r['_chatter_hz']:g}" for r in rows if r.get("_chatter_hz")})
    lines.append("ISE and IAE are on θ (rad²·s, rad·s). Energy is ∫u² dt of the force (N²·s). "
                 "σ_ss, the chattering frequency and the share of u's variance above 50 Hz are over the "
                 "last 20 % of each run, sampled at the log rate"
                 + (f" ({', '.join(rates)} Hz: a faster switching shows only as its mean per sample)"
                    if rates else "") + " (cpsmc.core.metrics). ")
    if table:
        lines.append(f"The paper prints its energy in '{table['energy_unit_as_printed']}' without saying "
                     f"how u was normalised; 'energy paper' is the printed value times "
                     f"{table['energy_multiplier']:g}, taken as N²·s, so that ratio is indicative only. ")
    if with_identified:
        chosen = identified()["energy"]["chosen"]
        lines.append(f"'ratio, identified' (python -m cpsmc.identify, docs/paper.md §6): the energy normalisation "
                     f"identified against the printed energies, {chosen['candidate']} × {chosen['scale']:.4g}, over "
                     "the printed value; "
                     + (f"the scale the table states ({chosen['reading']})" if chosen.get("fit") == "fixed" else
                        "a scale fitted to the STA and ASTA rows")
                     + ", which puts those rows within 5 %; shown only for the runs the identification ran. ")
    if normalization:
        lines.append(f"'energy norm.' is ∫(u/u_ref)² dt (s) with {normalization.split('with ', 1)[-1]}.")
    surfaces = {}
    for r in rows:
        if r.get("c") is not None:
            surfaces.setdefault(r["surface"], (r["c"], r.get("sliding_poles") or []))
    if surfaces:
        lines.append("")
        lines.append("Sliding surfaces (c1, c2, c3; sliding poles on the design model):")
        for name, (c, poles) in surfaces.items():
            what = SURFACE_NOTES.get(name, "")
            pretty = format_poles([complex(str(p).replace(" ", "")) for p in poles])
            lines.append(f"- `{name}`: c = ({', '.join(f'{v:.4g}' for v in c)}); poles "
                         f"{pretty}{'. ' + what if what else ''}")
    lines.append("")
    (sweep_dir / "table.md").write_text("\n".join(lines))


# --- the paper's claims ---------------------------------------------------------------
def _index(rows: list[dict], source: str) -> dict:
    """(controller, scenario) → {ise, iae, energy, ...} for ours or the paper's."""
    out = {}
    for r in rows:
        if r["surface"] != "preset":
            continue
        key = (r["controller"], r["scenario"])
        if source == "ours":
            if r["status"] == "ok":
                out[key] = {k: r[k] for k in ("ise", "iae", "energy", "chattering", "settling_time_s")}
        elif r["ise_paper"] is not None:
            out[key] = {k: r[f"{k}_paper"] for k in METRIC_KEYS}
    return out


def _pct(a, b):
    return 100.0 * (a / b - 1.0)


def claims_table1(rows: list[dict]) -> list[dict]:
    """The quantitative statements of section 3.1 (and the abstract) checked
    against the paper's own Table 1 and against our runs (the claimed numbers
    are in cpsmc/data/paper.json)."""
    data = {"paper": _index(rows, "paper"), "ours": _index(rows, "ours")}
    found = identified()
    same_runs = found is not None and all(
        (c, "nominal") in data["ours"] and math.isclose(
            data["ours"][(c, "nominal")]["energy"], found["default_rows"][f"{c}/nominal"]["energy"], rel_tol=1e-9)
        for c in ("fosmc", "sta", "asta"))
    if same_runs:
        # Under the identified scenarios (python -m cpsmc.identify): its nine runs; the
        # nominal rows are our runs' (the same config), so they keep settling and chattering.
        data["identified"] = {}
        for key, metrics in found["identified_rows"].items():
            ctrl, scen = key.split("/")
            extra = data["ours"].get((ctrl, scen), {}) if scen == "nominal" else {}
            data["identified"][(ctrl, scen)] = {**{k: v for k, v in extra.items() if k not in METRIC_KEYS},
                                                **metrics}
    said = paper_tables()["table1"]["claims"]
    mean = said["mean_increase_over_fosmc"]
    ctrls = ("fosmc", "sta", "asta")

    def have(d, keys):
        return all(k in d for k in keys)

    def least(metric):
        def check(d):
            out = []
            for s in SCENARIO_ORDER:
                keys = [(c, s) for c in ctrls]
                if have(d, keys):
                    out.append(d[("fosmc", s)][metric] < min(d[("sta", s)][metric], d[("asta", s)][metric]))
            return None if not out else all(out)
        return check

    def mean_increase(metric, target_ctrls, base_ctrl="fosmc"):
        def value(d):
            vals = []
            for s in SCENARIO_ORDER:
                for c in target_ctrls:
                    if have(d, [(c, s), (base_ctrl, s)]):
                        vals.append(_pct(d[(c, s)][metric], d[(base_ctrl, s)][metric]))
            return float(np.mean(vals)) if vals else None
        return value

    def scenario_change(metric, ctrl, scenario):
        def value(d):
            if have(d, [(ctrl, scenario), (ctrl, "nominal")]):
                return _pct(d[(ctrl, scenario)][metric], d[(ctrl, "nominal")][metric])
            return None
        return value

    def similar_energy(d):
        vals = [abs(_pct(d[("sta", s)]["energy"], d[("asta", s)]["energy"])) < 5.0
                for s in SCENARIO_ORDER if have(d, [("sta", s), ("asta", s)])]
        return None if not vals else all(vals)

    def converge_3s(d):
        vals = [d[(c, "nominal")].get("settling_time_s") for c in ctrls if (c, "nominal") in d]
        if len(vals) < 3 or "settling_time_s" not in d[("fosmc", "nominal")]:
            return None
        return all(v is not None and v < 3.0 for v in vals)

    def less_chattering(d):
        if not have(d, [(c, "nominal") for c in ctrls]) or "chattering" not in d[("fosmc", "nominal")]:
            return None
        return all(d[(c, s)]["chattering"] < d[("fosmc", s)]["chattering"]
                   for s in SCENARIO_ORDER for c in ("sta", "asta") if have(d, [(c, s), ("fosmc", s)])
                   and "chattering" in d[(c, s)] and "chattering" in d[("fosmc", s)])

    checks: list[dict] = [
        {"claim": "All three controllers bring θ to zero in less than 3 s (|θ| < 0.005 rad)",
         "kind": "bool", "fn": converge_3s},
        {"claim": "STA and ASTA have less chattering than FOSMC (total variation of u)",
         "kind": "bool", "fn": less_chattering},
        {"claim": "FOSMC delivers the least energy", "kind": "bool", "fn": least("energy")},
        {"claim": "FOSMC has the smallest ISE", "kind": "bool", "fn": least("ise")},
        {"claim": "FOSMC has the smallest IAE", "kind": "bool", "fn": least("iae")},
        {"claim": "STA and ASTA deliver similar energy (within 5 %)", "kind": "bool", "fn": similar_energy},
        {"claim": f"ISE of STA and ASTA is on average {mean['ise'] / 100 + 1:g} times FOSMC's "
                  f"(+{mean['ise']:g} %)", "kind": "pct",
         "claimed": mean["ise"], "fn": mean_increase("ise", ("sta", "asta"))},
        {"claim": f"IAE of STA and ASTA is on average {mean['iae']:g} % higher than FOSMC's", "kind": "pct",
         "claimed": mean["iae"], "fn": mean_increase("iae", ("sta", "asta"))},
        {"claim": f"Energy of STA and ASTA is {mean['energy']:g} % higher than FOSMC's", "kind": "pct",
         "claimed": mean["energy"], "fn": mean_increase("energy", ("sta", "asta"))},
    ]
    for ctrl, pct in said["disturbance_over_nominal"].items():
        ise, iae = pct["ise"], pct["iae"]
        checks.append({"claim": f"Disturbance raises {ctrl.upper()}'s ISE by {ise} % over nominal",
                       "kind": "pct", "claimed": ise, "fn": scenario_change("ise", ctrl, "disturbance")})
        checks.append({"claim": f"Disturbance raises {ctrl.upper()}'s IAE by {iae} % over nominal",
                       "kind": "pct", "claimed": iae, "fn": scenario_change("iae", ctrl, "disturbance")})
    for ctrl, pct in said["uncertainty_over_nominal_ise"].items():
        checks.append({"claim": f"Uncertainty lowers {ctrl.upper()}'s ISE by {-pct} % from nominal",
                       "kind": "pct", "claimed": pct, "fn": scenario_change("ise", ctrl, "uncertainty")})
    for ctrl, pct in said["disturbance_over_nominal_energy"].items():
        checks.append({"claim": f"Disturbance raises {ctrl.upper()}'s energy by {pct:g} % over nominal",
                       "kind": "pct", "claimed": pct, "fn": scenario_change("energy", ctrl, "disturbance")})
    return _evaluate(checks, data)


def _evaluate(checks: list[dict], data: dict) -> list[dict]:
    """Each check's value on the paper's table and on ours."""
    results = []
    for chk in checks:
        entry = {"claim": chk["claim"], "kind": chk["kind"], "claimed": chk.get("claimed")}
        for source in data:
            entry[source] = chk["fn"](data[source])
        results.append(entry)
    return results


def _change_vs(metric: str, ctrl: str, base: str, scenario: str = "nominal"):
    """% change of ``metric`` of ``ctrl`` against ``base`` in one scenario."""
    def value(d):
        if (ctrl, scenario) in d and (base, scenario) in d:
            return _pct(d[(ctrl, scenario)][metric], d[(base, scenario)][metric])
        return None
    return value


def claims_table2(rows: list[dict]) -> list[dict]:
    """The quantitative statements of section 3.2 and the conclusion, checked
    against the paper's own Table 2 and against our rigid-body runs."""
    data = {"paper": _index(rows, "paper"), "ours": _index(rows, "ours")}
    ctrls = ("fosmc", "sta", "asta")

    def converge_3s(d):
        if not all((c, "nominal") in d for c in ctrls) or "settling_time_s" not in d[("fosmc", "nominal")]:
            return None
        return all(d[(c, "nominal")]["settling_time_s"] is not None
                   and d[(c, "nominal")]["settling_time_s"] < 3.0 for c in ctrls)

    def fosmc_chatters_most(d):
        if not all((c, "nominal") in d for c in ctrls) or "chattering" not in d[("fosmc", "nominal")]:
            return None
        return all(d[(c, "nominal")]["chattering"] < d[("fosmc", "nominal")]["chattering"]
                   for c in ("sta", "asta"))

    checks: list[dict] = [
        {"claim": "The system converges in 3 s with all three controllers (|θ| < 0.005 rad)",
         "kind": "bool", "fn": converge_3s},
        {"claim": "FOSMC chatters more than STA and ASTA (total variation of u)", "kind": "bool",
         "fn": fosmc_chatters_most},
    ]
    said = paper_tables()["table2"]["claims"]
    for ctrl, pct in said["change_vs_fosmc"].items():
        for metric, claimed in pct.items():
            checks.append({"claim": f"{ctrl.upper()}'s {metric.upper() if metric != 'energy' else 'energy'} "
                                    f"is {-claimed} % smaller than FOSMC's",
                           "kind": "pct", "claimed": claimed, "fn": _change_vs(metric, ctrl, "fosmc")})
    checks.append({"claim": f"STA is {-said['sta_vs_asta_energy']:g} % more energy-efficient than ASTA "
                            "(conclusion)", "kind": "pct",
                   "claimed": said["sta_vs_asta_energy"], "fn": _change_vs("energy", "sta", "asta")})
    return _evaluate(checks, data)


def _verdict(entry: dict, source: str) -> str:
    value = entry[source]
    if value is None:
        return "n/a"
    if entry["kind"] == "bool":
        return "holds" if value else "does not hold"
    claimed = entry["claimed"]
    close = abs(value - claimed) <= max(0.25 * abs(claimed), 1.0)
    return f"{value:+.1f} % ({'matches' if close else 'differs'})"


def scenario_text(kind: str, values: dict) -> str:
    """The identified scenario ``kind`` with these values, in words."""
    return scenario_of(kind, values).events[0].describe()


def _identified_scenario(found: dict, kind: str) -> str:
    return f"{kind}: {scenario_text(kind, found['scenarios'][kind]['joint']['values'])}"


def write_claims(sweep_dir: Path, claims: list[dict], settings_note: str,
                 table_name: str = "table1") -> None:
    section_no, table_no = ("3.1", "1") if table_name == "table1" else ("3.2", "2")
    with_identified = any("identified" in c for c in claims)
    lines = [f"# The paper's claims (section {section_no}) against its own Table {table_no} "
             f"and against our runs\n",
             settings_note, "",
             "A percentage 'matches' when it is within 25 % (or 1 percentage point) of the claim.\n"]
    if with_identified:
        found = identified()
        lines.append("'Under the identified scenarios': our runs with the uncertainty and disturbance sizes fitted "
                     "to the paper's per-scenario changes (python -m cpsmc.identify, docs/paper.md §6): "
                     + "; ".join(_identified_scenario(found, k) for k in ("uncertainty", "disturbance")) + ".\n")
    lines += [f"| claim | in the paper's Table {table_no} | in our runs (defaults) |"
              + (" under the identified scenarios |" if with_identified else ""),
              "|---|---|---|" + ("---|" if with_identified else "")]
    for c in claims:
        lines.append(f"| {c['claim']} | {_verdict(c, 'paper')} | {_verdict(c, 'ours')} |"
                     + (f" {_verdict(c, 'identified')} |" if with_identified else ""))
    lines.append("")
    (Path(sweep_dir) / "claims.md").write_text("\n".join(lines))


# --- figures --------------------------------------------------------------------------
FIGURE_POINTS = 2000  # per series: a figure 720 px wide shows no more (the log's u_avg already averages)


def load_trajectory(job_dir: Path, max_points: Optional[int] = None) -> Optional[dict]:
    """State and control series of a job, read back from its ``run.mcap``
    (``job_dir`` may also be the .mcap file itself); ``max_points``: at most
    about that many rows, evenly spaced (a figure's)."""
    from mcap.records import Channel, Message

    path = Path(job_dir)
    path = path / "run.mcap" if path.is_dir() else path
    if not path.exists():
        return None
    topics = {"/cartpole/state": "state", "/controller/control": "control"}
    try:
        decoded = read_json_topics(path, list(topics), max_points)
    except Exception:  # a damaged file: the record-by-record reader below copes
        decoded = None
    if decoded is None:  # no summary (a crashed run) or a damaged chunk: take what is whole
        from cpsmc.io.recover import records, summary_records

        decoded = {topic: [] for topic in topics}
        counts: dict = {}
        skipped = 0
        with open(path, "rb") as f:
            # Record by record: a reader that seeks needs the summary a crash never wrote.
            # A finalised file's summary still names the channels of a damaged first chunk.
            channels = {r.id: r.topic for r in summary_records(f) if isinstance(r, Channel)}
            f.seek(0)
            for record in records(f, counts):
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and channels.get(record.channel_id) in topics:
                    try:
                        decoded[channels[record.channel_id]].append(json.loads(record.data))
                    except ValueError:
                        skipped += 1
        if counts.get("damaged_chunks") or counts.get("truncated") or skipped:
            log.warning("%s: %d damaged chunk(s) skipped (%d messages), %d undecodable messages%s", path,
                        counts.get("damaged_chunks", 0), counts.get("messages_lost", 0), skipped,
                        ", cut short" if counts.get("truncated") else "")
    series: dict[str, np.ndarray] = {}
    for topic, messages in decoded.items():
        for key in (messages[0] if messages else ()):
            series[f"{topics[topic]}.{key}"] = np.array(
                [math.nan if (v := r.get(key)) is None else v for r in messages], dtype=float)
    return series or None


PANELS = [("state.theta", "θ (rad)"), ("state.dtheta", "θ̇ (rad/s)"), ("state.y", "y (m)"),
          ("state.dy", "ẏ (m/s)"), ("control.u_avg", "mean u / u_ref"), ("control.sigma", "σ"),
          ("control.alpha", "α")]


FIG10_PANELS = [("state.theta", "θ (rad)"), ("control.u_avg", "mean u / u_ref")]


def write_figures(sweep_dir: Path, jobs: list[dict], panels=PANELS,
                  counterpart: str = "Figs. 3-9", whole: bool = True) -> list[Path]:
    """One PNG per scenario (and surface), all controllers overlaid. A figure
    of results drawn before (the same jobs' results, code and panels) is
    copied from the results store instead of drawn (:func:`cpsmc.io.store.figure_key`).
    A figure is filed into the store only if every member's log was read
    and the sweep ran whole (``whole``: :func:`incompleteness` found nothing)."""
    from cpsmc.io.store import figure_key

    store = _figure_store(jobs)
    written, to_draw = [], []
    for task, members in figure_tasks(sweep_dir, jobs, panels, counterpart):
        path = Path(task["path"])
        address = figure_key({"panels": panels, "counterpart": counterpart, "scenario": task["scenario"],
                              "surface": task["surface"], "points": FIGURE_POINTS}, members,
                             [Path(m["job_dir"]) / "run.mcap" for m in members]) \
            if store is not None else None
        written.append(path)
        if address is not None and store.fetch_figure(address, path):
            continue
        path.unlink(missing_ok=True)  # a new file, whatever the old one was linked to
        to_draw.append((address, task))
    figures: dict = {}  # one PanelFigure per stack of panels, drawn again for each task
    for address, task in to_draw:
        key = tuple(map(tuple, task["panels"]))
        if key not in figures:
            figures[key] = PanelFigure(task["panels"])
        complete = draw_figure(**task, figure=figures[key])
        if address is not None and complete and whole:  # a figure missing a job or its log is never kept
            try:
                store.file_figure(address, Path(task["path"]))
            except OSError:  # a store that cannot be written costs the next copy, not this figure
                pass
    return written


def figure_panels(table_name: Optional[str]) -> tuple[list, str]:
    """(panels, the paper's counterpart) of a sweep's figures."""
    return (FIG10_PANELS, "Fig. 10") if table_name == "table2" else (PANELS, "Figs. 3-9")


def figure_group(job: dict) -> tuple:
    """Which figure a job record is drawn in: (scenario, surface)."""
    return job.get("scenario"), job.get("surface", "preset")


def figure_tasks(sweep_dir: Path, jobs: list[dict], panels, counterpart: str) -> list[tuple[dict, list[dict]]]:
    """(:func:`draw_figure`'s arguments, the member jobs) of each figure: one
    per scenario and surface, its jobs in ``jobs``' order."""
    groups: dict[tuple, list[dict]] = {}
    for job in jobs:
        groups.setdefault(figure_group(job), []).append(job)
    out = []
    for (scenario, surface), members in groups.items():
        suffix = "" if surface == "preset" else f"_{surface}"
        task = {"path": str(Path(sweep_dir) / f"fig_{scenario}{suffix}.png"), "panels": [list(p) for p in panels],
                "counterpart": counterpart, "scenario": scenario, "surface": surface,
                "members": [{k: job.get(k) for k in FIGURE_JOB_KEYS} for job in members]}
        out.append((task, members))
    return out


FIGURE_JOB_KEYS = ("job_dir", "u_ref_N", "controller", "status")  # what a figure reads of a job


def draw_figure(path: str, panels: list, counterpart: str, scenario, surface: str, members: list[dict],
                figure: Optional["PanelFigure"] = None) -> bool:
    """Draw one scenario's figure (every member job's logged series) to
    ``path``; True if every member's log was read (the figure is complete).
    ``figure``: a :class:`PanelFigure` of these panels to draw it on (one of
    its own otherwise)."""
    figure = figure if figure is not None else PanelFigure(panels)
    if figure.panels != [tuple(p) for p in panels]:
        raise ValueError(f"figure: a figure of the panels {figure.panels}, not of {panels}")
    return figure.draw(path, counterpart, scenario, surface, members)


class PanelFigure:
    """A figure of stacked panels (``panels``: (series key, y label) pairs),
    drawn again for each scenario of a report.

    Its axes and their ticks are made once (a good part of what a new
    figure costs), and each drawing is what a new figure of the same panels
    would show: only the lines, the legend and the title change. A
    Figure of its own, drawn by Agg on savefig: no pyplot (no import of its
    backend machinery), no global state."""

    def __init__(self, panels: list):
        from matplotlib.figure import Figure

        self.panels = [tuple(p) for p in panels]
        height = 1.0 + 1.7 * len(panels)
        self.fig = Figure(figsize=(8, height))
        self.axes = self.fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (_, ylabel) in zip(self.axes, self.panels):
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
        self.axes[-1].set_xlabel("t (s)")
        # Fixed margins for the fixed stack of panels (tight_layout measures every label, which is slow).
        self.fig.subplots_adjust(left=0.11, right=0.98, bottom=0.5 / height, top=1 - 0.55 / height, hspace=0.12)

    def draw(self, path: str, counterpart: str, scenario, surface: str, members: list[dict]) -> bool:
        """One scenario's figure to ``path``; True if every member's log was read."""
        series = []
        complete = True
        for number, job in enumerate(members):
            traj = load_trajectory(Path(job["job_dir"]), FIGURE_POINTS)
            if traj is None:
                complete = False
                continue
            series.append((number, job, traj))
        for ax in self.axes:  # back to the axes of a new figure: no lines, no legend, limits from the data
            for line in list(ax.get_lines()):
                line.remove()
            if ax.get_legend() is not None:
                ax.get_legend().remove()
            ax.relim()
        for number, job, traj in series:
            u_ref = job.get("u_ref_N") or 1.0
            label = f"{job.get('controller')} ({job['status']})"
            color = f"C{number % 10}"  # one colour per controller in every panel (α: ASTA's only)
            for ax, (key, _) in zip(self.axes, self.panels):
                time_key = key.split(".")[0] + ".t"
                if key in traj and time_key in traj:
                    y = traj[key] / u_ref if key == "control.u_avg" else traj[key]
                    ax.plot(traj[time_key], y, lw=0.8, label=label, color=color)
        # A panel no member logs (α without ASTA) has a new figure's 0-1; with no line
        # in any panel, so has the shared time axis.
        drawn = any(ax.get_lines() for ax in self.axes)
        for ax in self.axes:
            if not ax.get_lines():
                ax.set_ylim(0.0, 1.0)
                ax.set_autoscaley_on(True)
        if not drawn:
            self.axes[0].set_xlim(0.0, 1.0)
            for ax in self.axes:
                ax.set_autoscalex_on(True)
        if self.axes[0].get_legend_handles_labels()[0]:  # a group whose logs are all unreadable has none
            self.axes[0].legend(loc="upper right", fontsize=8)
        self.fig.suptitle(f"Scenario {scenario}{' (' + surface + ' surface)' if surface != 'preset' else ''}: "
                          f"counterpart of the paper's {counterpart}")
        Path(path).unlink(missing_ok=True)
        self.fig.savefig(path, dpi=90, format="png")
        return complete


def _figure_store(jobs: list[dict]):
    """The results store of a sweep's jobs (``sweep.store`` relative to where
    the command ran), or None if it cannot be told or does not exist (a
    report makes no store: one its jobs never filed into, or a path read from
    an edited ``hydra.yaml``, stays untouched)."""
    from omegaconf import OmegaConf

    from cpsmc.io.store import ResultStore

    if not jobs:
        return None
    setting = job_config(jobs[0]).get("sweep.store")
    if not setting:
        return None
    try:
        cwd = str(OmegaConf.load(Path(jobs[0]["job_dir"]) / ".hydra" / "hydra.yaml").hydra.runtime.cwd)
    except Exception:
        return None
    store = ResultStore.configured(setting, cwd)
    return store if store.root.is_dir() else None


# --- entry points -----------------------------------------------------------------------
def report(sweep_dir: str | Path) -> dict:
    """Rebuild the tables, claims and figures of a sweep directory from its files."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"sweep directory not found: {sweep_dir}")
    jobs = collect(sweep_dir)
    if not jobs:
        raise FileNotFoundError(f"no job directories with results in {sweep_dir}")
    failed = sum(1 for job in jobs if job["status"] in ("error", "crashed", "unreadable"))  # no result from them
    for job in jobs:
        if job["status"] == "unreadable":
            print(f"report: {job['error']}: that job is marked unreadable", file=sys.stderr)
    for left in sweep_dir.glob(".fig_*.png.early"):  # an older cpsmc's figure process, killed mid-draw
        left.unlink(missing_ok=True)
    if any(j.get("montecarlo_shard") for j in jobs):  # its shards merged: the sweep's one result
        return {**STUDIES.get("montecarlo")(sweep_dir, jobs), "jobs": len(jobs), "failed": failed}
    table_name = which_table(jobs)
    rows = table_rows(jobs, table_name)
    normalization = next((j.get("energy_normalization") for j in jobs if j.get("energy_normalization")),
                         None)
    mixed = mixed_sweeps(jobs)
    if mixed:
        print(f"warning: {sweep_dir}: {mixed}", file=sys.stderr)
    incomplete = incompleteness(jobs, sweep_dir)
    banner = " ".join(filter(None, [f"**Mixed sweeps:** {mixed}." if mixed else "", incomplete]))
    write_tables(sweep_dir, rows, table_name, normalization, banner)
    claims = []
    if table_name in CLAIMS:
        claims = CLAIMS[table_name](rows)
        write_claims(sweep_dir, claims, " ".join(filter(None, [banner, _settings_note(jobs)])), table_name)
    if any(j.get("experiment_name") == "faults" for j in jobs):
        write_faults_table(sweep_dir, jobs)
    for name in STUDIES.names():  # each study's own outputs, for the jobs of its experiment
        if name != "montecarlo" and any(j.get("experiment_name") == name for j in jobs):
            STUDIES.get(name)(sweep_dir, jobs)
    figures = write_figures(sweep_dir, jobs, *figure_panels(table_name), whole=not incomplete)
    return {"jobs": len(jobs), "failed": failed, "table": table_name, "claims": claims,
            "figures": [str(p) for p in figures], "incomplete": bool(incomplete)}


def mixed_sweeps(jobs: list[dict]) -> str:
    """What says that a directory holds the jobs of more than one sweep
    command ('' if it does not): two job directories with results and one job
    number (``hydra.job.num`` in their ``.hydra/hydra.yaml``: every sweep
    numbers its jobs from 0), as a second ``-m`` into the same
    ``hydra.sweep.dir`` leaves them. A re-run of the same sweep writes the same
    directories again, so it is not one; nor are jobs that never started."""
    by_number: dict = {}
    for job in jobs:
        if job["status"] == "aborted":
            continue
        number = _job_number(Path(job["job_dir"]))
        if number is not None:
            by_number.setdefault(number, []).append(Path(job["job_dir"]).name)
    twice = {number: names for number, names in by_number.items() if len(names) > 1}
    if not twice:
        return ""
    number, names = min(twice.items())
    return (f"it holds the jobs of more than one sweep command (job {number}: {', '.join(sorted(names))}), "
            f"and the table and claims mix them; give each sweep its own hydra.sweep.dir")


def _job_number(job_dir: Path) -> Optional[int]:
    """``hydra.job.num`` of a job, from its ``.hydra/hydra.yaml`` (None if unreadable)."""
    try:
        number = _read_yaml(job_dir / ".hydra" / "hydra.yaml", resolve=False)["hydra"]["job"]["num"]
    except Exception:  # no such file, not YAML, not Hydra's: no number to compare
        return None
    return number if isinstance(number, int) else None


def incompleteness(jobs: list[dict], sweep_dir: Path) -> str:
    """A banner for a sweep that did not run whole ('' if it did): jobs
    aborted, never started, crashed or unreadable, and a stop by signal."""
    from cpsmc.common import stopping
    def injected(job) -> bool:  # experiment=faults: stopping safely is the run's result
        fault = job.get("fault") or {}
        return job["status"] == "aborted" and fault.get("kind", "none") != "none" and fault.get("detected")

    unfinished = [j for j in jobs if j["status"] in ("aborted", "crashed", "unreadable") and not injected(j)]
    reasons = []
    if stopping.received():
        reasons.append(f"the sweep was stopped by {stopping.received()}")
    if unfinished:
        not_started = sum(1 for j in unfinished if str(j.get("abort_reason", "")).startswith("not started"))
        reasons.append(f"{len(unfinished)} of {len(jobs)} jobs did not finish"
                       + (f" ({not_started} never started)" if not_started else ""))
    return f"**Incomplete:** {'; '.join(reasons)}." if reasons else ""

def _scenario_config(jobs: list[dict], name: str) -> Optional[dict]:
    """The scenario config of the first job that ran scenario ``name``."""
    for job in jobs:
        cfg = _job_yaml(job) if job.get("scenario") == name else None
        if cfg is not None:
            return cfg["scenario"]
    return None


def _job_yaml(job: dict) -> Optional[dict]:
    """A job's saved config, or None when it has none or it cannot be read
    (:func:`job_record` marked the job unreadable)."""
    path = Path(job["job_dir"]) / ".hydra" / "config.yaml"
    if job.get("status") == "unreadable" and not job.get("_config") or not path.exists():
        return None
    try:
        return _read_yaml(path)
    except Exception:
        return None


def _settings_note(jobs: list[dict]) -> str:
    cfg = next((c for c in map(_job_yaml, jobs) if c is not None), None)
    if cfg is None:
        return ""
    unc = _scenario_config(jobs, "uncertainty")
    dist = _scenario_config(jobs, "disturbance")
    integrator = "pymunk" if cfg["plant"].get("backend") == "pymunk" else "RK4"
    parts = [f"Settings: {cfg['plant'].get('backend')} plant, model {cfg['plant'].get('model')}, "
             f"{integrator} step {cfg['plant'].get('dt')} s, "
             f"control period {cfg['controller'].get('Ts')} s, {cfg.get('duration')} s runs."]
    short = [j for j in jobs if j["status"] in ("aborted", "crashed", "unreadable", "error")]
    if short:  # their numbers are of shorter runs than the configured duration, or none at all
        parts.append(f"{len(short)} job(s) ended before {cfg.get('duration')} s ("
                     + ", ".join(sorted({j['status'] for j in short})) + "): their rows are not full runs.")
    if unc:
        parts.append(f"Uncertainty (not specified by the paper): {unc['masses']} mass(es) "
                     f"x{unc['factor']} from {unc['start_s']} s.")
    if dist:
        parts.append(f"Disturbance (not specified by the paper): {dist['amplitude_N']} N on the cart "
                     f"for {dist['duration_s']} s from {dist['start_s']} s.")
    return " ".join(parts)


CLAIMS = {"table1": claims_table1, "table2": claims_table2}


def log_complete(job_dir: Path, cycles: Optional[int]) -> bool:
    """The job's run.mcap is finalised (has its summary) and holds one state
    message per control period the loop ran."""
    from mcap.reader import make_reader

    path = Path(job_dir) / "run.mcap"
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:
        return False
    if summary is None or summary.statistics is None:
        return False
    counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0)
              for c in summary.channels.values()}
    return cycles is None or counts.get("/cartpole/state") == cycles


def dash(value) -> str:
    """A table cell: '–' for a value a run does not have."""
    return "–" if value is None else str(value)


def write_faults_table(sweep_dir: Path, jobs: list[dict]) -> list[dict]:
    """faults.md / faults.csv of an ``experiment=faults`` sweep."""
    rows = []
    for job in jobs:
        fault = job.get("fault") or {"kind": "none", "severity": 0.0}
        loop = job.get("loop") or {}
        link = fault.get("link") or {}
        rejected = sum((fault.get("rejected_by_controller") or {}).values()) + \
            sum((fault.get("rejected_by_cart") or {}).values())
        rows.append({
            "fault": fault["kind"], "severity": fault.get("severity"), "status": job["status"],
            "reason": job.get("abort_reason"),
            "stayed_up": job["status"] == "ok",
            "detected": fault.get("detected", False), "detected_by": fault.get("detected_by"),
            "time_to_safe_stop_s": fault.get("time_to_safe_stop_s"),
            "frames_lost": link.get("dropped", 0), "frames_corrupted": link.get("corrupted", 0),
            "frames_rejected": rejected, "sync_retries": loop.get("sync_retries"),
            "missed_deadlines": loop.get("missed_deadlines"),
            "log_complete": log_complete(Path(job["job_dir"]), loop.get("cycles")),
        })
    order = {kind: i for i, kind in enumerate(("none", "drop", "latency", "duplicate", "reorder", "corrupt",
                                               "sensor_silent", "sensor_stuck", "motor_dead",
                                               "controller_dead"))}
    rows.sort(key=lambda r: (order.get(r["fault"], 99), r["severity"] or 0))
    with open(Path(sweep_dir) / "faults.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows([{k: ("" if v is None else v) for k, v in r.items()} for r in rows])
    hals = {str((j.get("fault") or {}).get("hal", "can")) for j in jobs}
    where = "on the CAN link (hal=can)" if hals == {"can"} else "on the simulated cart (hal=sim)"
    lines = [f"# Faults {where}: ASTA at 100 Hz, fault from 1 s\n",
             "| fault | severity | stayed up | detected (by) | fault → motors off | frames lost / corrupted / "
             "rejected | Sync retries | missed deadlines | log complete |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sev = "" if not r["severity"] else (f"{r['severity'] * 1e3:g} ms" if r["fault"] == "latency"
                                            else f"{100 * r['severity']:g} %")
        detected = f"yes ({r['detected_by']})" if r["detected"] else "no"
        stop = "–" if r["time_to_safe_stop_s"] is None else f"{r['time_to_safe_stop_s'] * 1e3:.0f} ms"
        up = "yes" if r["stayed_up"] else f"no: {r['reason'] or r['status']}"
        lines.append(f"| {r['fault']} | {sev} | {up} | {detected} | {stop} | {r['frames_lost']} / "
                     f"{r['frames_corrupted']} / {r['frames_rejected']} | {dash(r['sync_retries'])} | "
                     f"{dash(r['missed_deadlines'])} | {'yes' if r['log_complete'] else 'no'} |")
    (Path(sweep_dir) / "faults.md").write_text("\n".join(lines) + "\n")
    return rows


class SweepReportCallback(Callback):
    """Writes the sweep report when a multirun ends. It never breaks the sweep
    (its results stay on disk); a report that could not be written, or a
    sweep whose every job failed (error, crashed, unreadable), makes the command exit 1
    (:mod:`cpsmc.common.outcome`)."""

    def on_multirun_end(self, config, **kwargs) -> None:
        from cpsmc.common import outcome

        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            out = report(sweep_dir)
            for where, summary in out.get("montecarlo", []):
                print(f"montecarlo: {summary['shards_merged']} shards merged"
                      f"{' (incomplete)' if summary.get('incomplete') else ''}; stayed up: "
                      + ", ".join(f"{r['controller']} {100 * r['stayed_up']:.1f} %" for r in summary["montecarlo"])
                      + f" -> {Path(where) / 'summary.md'}", flush=True)
            if not out.get("montecarlo"):
                print(f"report: {out['jobs']} jobs{' (incomplete)' if out['incomplete'] else ''} -> "
                      f"{sweep_dir / 'table.md'}", flush=True)
            if out["failed"] == out["jobs"]:  # no job left a result: nothing was computed
                print(f"sweep: all {out['jobs']} jobs failed (an error, a crash or an unreadable result; "
                      f"their metrics.json and the report say which)", file=sys.stderr)
                outcome.fail()
            elif out["failed"]:
                print(f"sweep: {out['failed']} of {out['jobs']} jobs failed (their metrics.json and the report "
                      "say which)", file=sys.stderr)
        except Exception as exc:  # the sweep's results stay on disk either way
            print(f"report: could not be written ({first_line(exc)}); rerun: python -m cpsmc.report {sweep_dir}",
                  file=sys.stderr)
            outcome.fail()
        if config.get("experiment_name") == "tune":
            try:
                path, load = write_tuned_controller(sweep_dir)
                print(f"tune: best gains -> {path}\n  load them with: {load}", flush=True)
            except Exception as exc:
                print(f"tune: could not write the best gains ({exc})", file=sys.stderr)


def write_tuned_controller(sweep_dir: Path) -> tuple[Path, str]:
    """``<sweep>/controller/<name>_tuned.yaml`` from the Optuna sweeper's
    ``optimization_results.yaml``: the sweep's controller config with the best
    parameters, loadable as ``controller=<name>_tuned`` with the sweep dir on
    Hydra's search path."""
    import yaml

    sweep_dir = Path(sweep_dir)
    results = _read_yaml(sweep_dir / "optimization_results.yaml")
    job_cfg = next(p / ".hydra" / "config.yaml" for p in sorted(sweep_dir.iterdir())
                   if (p / ".hydra" / "config.yaml").exists())
    job = _read_yaml(job_cfg)
    controller = dict(job["controller"])
    plant = f"plant={job['plant']['backend']} plant.model={job['plant']['model']} plant.dt={job['plant']['dt']}"
    for key, value in results["best_params"].items():
        if not key.startswith("controller."):
            raise ValueError(f"only controller.* parameters can be written as gains, got {key}")
        controller[key.split(".", 1)[1]] = value
    name = controller["name"]
    out = sweep_dir / "controller" / f"{name}_tuned.yaml"
    out.parent.mkdir(exist_ok=True)
    load = (f"python experiments/run.py hydra.searchpath=[file://{sweep_dir.resolve()}] "
            f"controller={name}_tuned {plant}")
    header = (f"# Tuned by experiment=tune in {sweep_dir.resolve()}: best objective "
              f"{results['best_value']:.6g} (ISE + objective.energy_weight * energy_normalized).\n"
              f"# Tuned on {plant}. Load with:\n#   {load}\n")
    body = yaml.safe_dump({"defaults": [name, "_self_"], **controller}, sort_keys=False)
    out.write_text(header + body)
    return out, load


def readme_table(sweep_dir: Path) -> list[str]:
    """The rows of the docs' Table 1 or Table 2 for a table1/table2 sweep,
    exactly as docs/tutorials/reproduce.md prints them (``python -m cpsmc.report
    DIR --readme``; tests/test_docs.py holds the page to this)."""
    with open(Path(sweep_dir) / "table.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    table = which_table(collect(Path(sweep_dir)))
    if table not in ("table1", "table2"):
        raise ValueError(f"{sweep_dir}: not a table1 or table2 sweep")
    multiplier = paper_tables()[table]["energy_multiplier"]

    def g(v):
        return "" if v in ("", None) else format(float(v), ".4g")

    def f2(v):
        return "" if v in ("", None) else f"{float(v):.2f}"

    out = []
    if table == "table1":
        for r in rows:
            out.append(f"| {r['controller']} | {r['scenario']} | {g(r['ise'])} | {g(r['ise_paper'])} | "
                       f"{f2(r['ise_ratio'])} | {g(r['iae'])} | {g(r['iae_paper'])} | {f2(r['iae_ratio'])} | "
                       f"{g(r['energy'])} | {float(r['energy_paper']) / multiplier:.3f} |")
        return out
    fell = [r for r in rows if r["surface"] != "preset"]
    for r in rows:
        if r["surface"] == "preset":
            out.append(f"| {r['controller']} | preset | {r['status']} | {g(r['ise'])} | {g(r['ise_paper'])} | "
                       f"{g(r['iae'])} | {g(r['iae_paper'])} | {g(r['energy'])} | "
                       f"{float(r['energy_paper']) / multiplier:.3f} |")
    if fell:
        status = {(r["status"], f"{float(r['fell_at_s']):.2f}" if r["fell_at_s"] else "") for r in fell}
        text = "; ".join(f"{s} at {t} s" if t else s for s, t in sorted(status))
        out.append(f"| {', '.join(r['controller'] for r in fell)} | as printed | {text} | | | | | | |")
    return out


def main(argv: Optional[list[str]] = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m cpsmc.report",
                                     description="The tables, claims and figures of a sweep, from its files.")
    parser.add_argument("sweep_dir", metavar="SWEEP_DIR", help="the sweep's directory (hydra.sweep.dir)")
    parser.add_argument("--readme", action="store_true", help="print the README's table of this sweep instead")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    from cpsmc.common import settings

    # A sweep without the files (or, for --readme, the rows) this needs; anything else is a bug.
    expected = (FileNotFoundError, ValueError) if args.readme else FileNotFoundError
    try:
        if args.readme:
            print("\n".join(readme_table(Path(args.sweep_dir))))
            return 0
        out = report(args.sweep_dir)
    except expected as exc:
        if settings.debug():
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"report: {out['jobs']} jobs, table {out['table'] or 'none'} -> {Path(args.sweep_dir) / 'table.md'}")
    return 0
