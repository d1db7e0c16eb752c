"""The Evaluate page's widgets: dataset picker and generator, job monitor, results, worst misses."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import streamlit as st

from ui import cache, common, state


def _folder_datasets(root: Path) -> list[str]:
    """Folders under `root` (two levels) holding folder-format samples (``*_mask.png``)."""
    if not root.is_dir():
        return []
    found = []
    for folder in sorted([root, *root.glob("*"), *root.glob("*/*")]):
        if folder.is_dir() and next(folder.glob("*_mask.png"), None) is not None:
            found.append("." if folder == root else folder.relative_to(root).as_posix())
    return found


def dataset_picker() -> Path | None:
    """Choose a folder-format dataset under the data root; refuses paths outside it."""
    root = common.data_root()
    pending = state.take_pending_dataset()
    if pending is not None:
        st.session_state[state.EVAL_DATASET] = pending
    typed = st.text_input(
        f"Dataset folder, relative to the data root {root}",
        key=state.EVAL_DATASET,
        placeholder="e.g. world-fishy-0",
    )
    known = _folder_datasets(root)
    if known:
        st.caption("Found under the data root: " + ", ".join(f"`{k}`" for k in known))
    if not typed:
        st.info("Type a dataset folder, or generate one from the embedded world below.")
        return None
    folder = common.folder_under_root(typed)
    if folder is None:
        return None
    if next(folder.glob("*_mask.png"), None) is None:
        st.error(f"{typed}: not a folder-format dataset (no NAME_mask.png files).")
        return None
    return folder


def dataset_generator() -> None:
    """Generate a FishyRails-style folder from the embedded world in a background process."""
    from core.io.images import ImageError, resolve_under

    with st.expander("Generate a dataset from the embedded world"):
        count_col, seed_col = st.columns(2)
        count = count_col.number_input(
            "Obstacle crops", 4, 2000, 40, step=4, key=state.EVAL_GENERATE_COUNT
        )
        seed = seed_col.number_input("Seed", 0, 10_000, 0, key=state.EVAL_GENERATE_SEED)
        name = f"world-fishy-{int(seed)}-{int(count)}"
        st.caption(f"Writes `{name}` under the data root (obstacle crops and their clean twins).")
        busy = state.background_job() is not None
        if st.button("Generate", disabled=busy, key=state.EVAL_GENERATE):
            try:
                out_dir = resolve_under(common.data_root(), name)
            except ImageError as err:
                st.error(str(err))
                return
            state.start_job(
                "generate",
                ["data", "fishy", "--out", str(out_dir), "--n", str(int(count))]
                + ["--seed", str(int(seed))],
                data_dir=out_dir,
            )
            st.rerun()


def evaluation_starter(weights: str, data_dir: Path | None) -> None:
    """The button that starts ``python -m core evaluate`` in the background."""
    busy = state.background_job() is not None
    if st.button(
        f"Evaluate {weights}", type="primary", disabled=busy or data_dir is None, key=state.EVAL_RUN
    ):
        state.start_evaluation(weights, data_dir)
        st.rerun()


def _progress(path: Path) -> tuple[int, int]:
    try:
        lines = path.read_text(encoding="utf-8").strip().splitlines()
        last = json.loads(lines[-1]) if lines else {}
    except (OSError, ValueError):
        last = {}
    return int(last.get("done", 0)), int(last.get("total", 0))


def job_monitor() -> None:
    """Show the background job, if any, polled once a second while the page stays usable."""
    if state.background_job() is not None:
        _job_monitor()


@st.fragment(run_every=1.0)
def _job_monitor() -> None:
    # Registered only while a job exists: when it ends, the full rerun below drops the timer.
    job = state.background_job()
    if job is None:
        return
    if not job.finished:
        done, total = _progress(job.progress_path) if job.progress_path else (0, 0)
        label = "Evaluating" if job.kind == "evaluate" else "Generating the dataset"
        text = f"{label}: {done} of {total} images" if total else f"{label}..."
        st.progress(done / total if total else 0.0, text=text)
        if st.button("Stop", key=state.JOB_STOP):
            job.process.terminate()
        return
    if job.process.returncode != 0:
        common.job_failure(job, dismiss_key=state.JOB_DISMISS, forget=state.clear_background_job)
        return
    state.clear_background_job()
    if job.kind == "evaluate":
        try:
            report = json.loads(job.report_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            st.error(f"The evaluation finished but its report is unreadable: {err}")
            return
        state.set_evaluation_report(report, job.data_dir)
    else:
        state.set_pending_dataset(job.data_dir.relative_to(common.data_root()).as_posix())
    st.rerun()


def earlier_reports() -> None:
    """Open a report written by an earlier evaluation (``runs/eval-*/report.json``)."""
    reports = sorted(state.runs_root().glob("eval-*/report.json"), reverse=True)[:20]
    if not reports:
        return
    with st.expander("Open an earlier evaluation"):
        choice = st.selectbox(
            "Report", reports, format_func=lambda p: p.parent.name, key=state.EVAL_EARLIER
        )
        if st.button("Open", key=state.EVAL_OPEN):
            try:
                report = json.loads(choice.read_text(encoding="utf-8"))
            except (OSError, ValueError) as err:
                st.error(f"Unreadable report {choice}: {err}")
                return
            from core.io.images import ImageError, resolve_under

            try:  # the report names its data set; images are only shown from under the data root
                data_dir = resolve_under(common.data_root(), str(report.get("data", "")))
            except ImageError as err:
                st.error(f"This report's data set cannot be shown: {err}")
                return
            state.set_evaluation_report(report, data_dir)
            st.rerun()


def _as_float(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, (int, float)) else "n/a"


def evaluation_results() -> None:
    """Metrics, ROC curve, F1 over K x theta and the worst misses of the last report."""
    import plotly.express as px
    import plotly.graph_objects as go

    shown = state.evaluation_report()
    if shown is None:
        return
    report, data_dir = shown
    weights = Path(str(report.get("weights", "?"))).stem
    st.subheader(f"Results: {weights} on {data_dir.name}")
    columns = st.columns(6)
    for column, (label, value) in zip(
        columns,
        (
            ("Pixel AUROC", _as_float(report.get("auroc"))),
            ("AP", _as_float(report.get("ap"))),
            ("FPR at 95% TPR", _as_float(report.get("fpr95"))),
            ("Best F1", _as_float(report.get("f1_best"))),
            ("F1 at default", _as_float(report.get("f1_default"))),
            ("Images (with obstacle)", f"{report.get('n', '?')} ({report.get('n_pos', '?')})"),
        ),
        strict=True,
    ):
        column.metric(label, value)
    st.caption(
        f"Best F1 at K = {report.get('k_best')}, theta = {report.get('theta_best')}; "
        f"default setting K = {report.get('k')}, theta = {report.get('theta')}."
    )
    roc_col, grid_col = st.columns(2)
    roc = report.get("roc") or {}
    if roc.get("fpr"):
        figure = go.Figure(go.Scatter(x=roc["fpr"], y=roc["tpr"], mode="lines", name="ROC"))
        figure.add_trace(
            go.Scatter(x=[0, 1], y=[0, 1], mode="lines", line={"dash": "dot"}, name="chance")
        )
        figure.update_layout(
            title="Pixel ROC inside the rail mask",
            xaxis_title="false-positive rate",
            yaxis_title="true-positive rate",
            height=420,
        )
        roc_col.plotly_chart(figure, width="stretch")
    grid = report.get("f1_grid") or {}
    if grid.get("f1"):
        heat = px.imshow(
            grid["f1"],
            x=[f"{t:.2f}" for t in grid["thresholds"]],
            y=[str(k) for k in grid["kernels"]],
            zmin=0.0,
            zmax=1.0,
            color_continuous_scale="Viridis",
            labels={"x": "theta", "y": "K", "color": "F1"},
            aspect="auto",
            title="Image-level F1 over K x theta",
        )
        # Categorical axes: the K grid (7, 11, 15, ...) is not evenly spaced.
        heat.update_layout(height=420, xaxis_type="category", yaxis_type="category")
        grid_col.plotly_chart(heat, width="stretch")
    obstacles_found(report)
    worst_misses(report, data_dir)


def obstacles_found(report: dict[str, Any]) -> None:
    """Which obstacle kinds the default setting finds (FishyRails sets with an index.json)."""
    categories = (report.get("by_obstacle") or {}).get("category") or {}
    if not categories:
        return
    st.subheader("Obstacles found at the default setting, by kind")
    rows = sorted(  # the most often missed kinds first
        (
            {"obstacle": k, "found": c["found"], "of": c["n"], "rate": c["found"] / max(c["n"], 1)}
            for k, c in categories.items()
        ),
        key=lambda row: row["rate"],
    )
    st.dataframe(
        rows,
        hide_index=True,
        width="stretch",
        column_config={"rate": st.column_config.ProgressColumn("rate", min_value=0, max_value=1)},
    )


def _miss_order(entry: dict[str, Any]) -> tuple[int, float]:
    # Missed obstacles with the weakest evidence first, then false alarms with the strongest.
    density = float(entry.get("max_density") or 0.0)
    return (0, density) if entry.get("has_obstacle") else (1, -density)


def _is_wrong(entry: dict[str, Any]) -> bool:
    # `correct` (found, centroid in the box) only speaks for obstacle images; an obstacle-free
    # image is wrong only when something was found on it.
    if entry.get("has_obstacle"):
        return not entry.get("correct")
    return bool(entry.get("found"))


def worst_misses(report: dict[str, Any], data_dir: Path, limit: int = 8) -> None:
    """The images the default setting got wrong, worst first, from the report's ``per_image``."""
    from core.io.images import ImageError, resolve_under

    wrong = sorted(
        (e for e in report.get("per_image") or [] if _is_wrong(e)), key=_miss_order
    )[:limit]
    st.subheader("Worst misses at the default setting")
    if not wrong:
        st.success("Every image was classified correctly at the default setting.")
        return
    for column, entry in zip(st.columns(4) * 2, wrong, strict=False):
        name = str(entry.get("name", ""))
        if entry.get("has_obstacle"):
            why = "missed" if not entry.get("found") else "found in the wrong place"
        else:
            why = "false alarm"
        caption = f"{name}: {why}, peak density {_as_float(entry.get('max_density'))}"
        try:
            candidates = [name, f"{name}.png", f"{name}.jpg"]
            path = next(
                (p for c in candidates if (p := resolve_under(data_dir, c)).is_file()), None
            )
            if path is None:
                column.caption(f"{caption} (image not found)")
                continue
            column.image(cache.dataset_image(str(path)), caption=caption, width="stretch")
        except ImageError as err:
            column.caption(f"{caption} ({err})")
