"""The Train page's widgets: adapt the detector to a line's own frames (`core.adapt`).

The adaptation runs as ``python -m core adapt`` in a child process (one per server at a time);
this page starts it, polls its progress file once a second in a fragment (progress bar, ETA,
live loss chart, stop button) and, when it ends, shows the before/after table on the held-out
frames and offers the new weights, which the sidebar's picker lists from then on.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import streamlit as st

from core.adapt import ENSEMBLE_FAR_BIAS, ENSEMBLE_PARTNER
from core.evaluate import CLEAN_FLAG_TARGET, SETTING_TOLERANCE
from ui import cache, common, state

# A weights name becomes a file name and a URL value: keep it plain.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")


@dataclass(frozen=True, slots=True)
class AdaptRequest:
    """What the form asks for: frames folder, weights name, steps, masks, world mix, proposer.

    `far_bias` is `core.adapt.AdaptSettings.far_bias` (0: obstacle feet on every image row alike).
    """

    frames_dir: Path
    name: str
    steps: int
    propose: bool
    world: bool
    railmask: bool = False
    ensemble: tuple[str, ...] = ()
    far_bias: float = 0.0


def frames_picker() -> Path | None:
    """A folder of the user's frames under the data root, with how many have a rail mask."""
    from core.adapt import count_line_frames

    root = common.data_root()
    typed = st.text_input(
        f"Folder of your frames, relative to the data root {root}",
        key=state.TRAIN_FRAMES,
        placeholder="e.g. my-line",
        help="NAME.png frames of your line, obstacle-free or mostly so, with NAME_mask.png rail "
        "masks beside them (0/1 or 0/255) from the Label or Reproject page, or proposed here.",
    )
    if not typed:
        st.info("Type the folder of your frames (it must lie under the data root).")
        return None
    folder = common.folder_under_root(typed)
    if folder is None:
        return None
    frames, masks = count_line_frames(folder)
    if frames == 0:
        st.error(f"{typed}: no images found.")
        return None
    st.caption(f"{frames} frames, {masks} with a rail mask.")
    return folder


def adapt_form(base: str, frames_dir: Path | None) -> AdaptRequest | None:
    """Name, steps, mask source and world mix; None while the inputs are incomplete."""
    from core.io.weights import is_shipped

    name_col, steps_col = st.columns(2)
    name = name_col.text_input(
        "Name of the new weights", value=f"{base}_line", key=state.TRAIN_NAME
    ).strip()
    steps = steps_col.number_input(
        "Fine-tuning steps",
        min_value=20,
        max_value=3000,
        value=800,  # core.adapt.AdaptSettings.steps
        step=20,
        key=state.TRAIN_STEPS,
        help="On 2 CPU cores without native bfloat16, 800 steps took about 9 minutes, and 720 "
        f"about 15 with {ENSEMBLE_PARTNER} averaged in; on a CPU with it, that pair took 7-10 "
        "minutes (docs/BENCHMARKS.md).",
    )
    propose = st.checkbox(
        "Propose the rail masks that are missing (rail-mask proposer)",
        value=True,
        key=state.TRAIN_PROPOSE,
    )
    world = st.checkbox(
        "Mix in a small part of the embedded world (keeps what the detector knew)",
        value=True,
        key=state.TRAIN_WORLD,
    )
    railmask = st.checkbox(
        "Also fine-tune the rail-mask proposer on the given masks (20 or more; about 5 min more)",
        value=False,
        key=state.TRAIN_RAILMASK,
        help="The adapted detector then proposes its masks with it, where it beats the shipped "
        "proposer on the held-out frames.",
    )
    ensemble: tuple[str, ...] = ()
    pair = cache.weight_card(base).get("model") == "ensemble"  # adapted member by member already
    if (
        base != ENSEMBLE_PARTNER
        and not pair
        and st.checkbox(
            f"Also adapt {ENSEMBLE_PARTNER} and average the two maps (about twice the time)",
            value=False,
            key=state.TRAIN_ENSEMBLE,
            help="Two receptive fields err in different places: on the stand-in line the average "
            "of the adapted local_rf21 and local_rf51 found more obstacles than either alone "
            "(docs/BENCHMARKS.md). As measured there, the pair is adapted with more obstacles "
            "pasted far away (core adapt --far-bias 2). Scoring then costs both networks.",
        )
    ):
        ensemble = (ENSEMBLE_PARTNER,)
    if not _NAME.match(name):
        st.error("A name is 1-64 letters, digits, '-' or '_', starting with a letter or digit.")
        return None
    if is_shipped(name):
        st.error(f"{name} is a shipped weights name; choose another.")
        return None
    if frames_dir is None:
        return None
    return AdaptRequest(
        frames_dir,
        name,
        int(steps),
        bool(propose),
        bool(world),
        bool(railmask),
        ensemble=ensemble,
        far_bias=ENSEMBLE_FAR_BIAS if ensemble or pair else 0.0,
    )


def adapt_starter(base: str, request: AdaptRequest | None) -> None:
    """The start button (disabled while an adaptation runs anywhere on this server)."""
    busy = state.adaptation_job() is not None or state.running_adaptation() is not None
    if busy and state.adaptation_job() is None:
        st.info("Another session is adapting a detector; this server runs one at a time.")
    label = f"Adapt {base} to these frames"
    if st.button(label, type="primary", disabled=busy or request is None, key=state.TRAIN_START):
        try:
            state.start_adaptation(
                request.frames_dir,
                request.name,
                base=base,
                steps=request.steps,
                propose=request.propose,
                world=request.world,
                railmask=request.railmask,
                ensemble=request.ensemble,
                far_bias=request.far_bias,
            )
        except (state.TrainingBusy, OSError) as err:
            st.error(str(err))
            return
        st.rerun()


def adapt_monitor() -> None:
    """The running adaptation of this session, polled once a second; the page stays usable."""
    if state.adaptation_job() is not None:
        _adapt_monitor()


def _minutes(seconds: float | None) -> str:
    if seconds is None:
        return "estimating"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes} min {secs:02d} s"


@st.fragment(run_every=1.0)
def _adapt_monitor() -> None:
    from core.train.run import read_progress

    job = state.adaptation_job()
    if job is None:
        return
    progress = read_progress(job.progress_path)
    if not job.finished:
        if progress.total:
            text = (
                f"Training: step {progress.step} of {progress.total}, "
                f"about {_minutes(progress.eta_s)} left"
            )
        else:
            text = f"Preparing: {progress.message or 'starting'}"
        st.progress(progress.fraction, text=text)
        if progress.losses:
            st.line_chart(
                {"loss": [loss for _, loss in progress.losses]},
                x_label="log line (every 10 steps)",
                y_label="training loss",
                height=220,
            )
        if st.button("Stop", key=state.TRAIN_STOP):
            job.process.terminate()
        return
    if job.process.returncode != 0:
        common.job_failure(job, dismiss_key=state.TRAIN_DISMISS, forget=state.end_adaptation_job)
        return
    state.end_adaptation_job()
    state.set_adapted_weights(Path(job.report_path).stem)
    cache.forget_weight_lists()  # the picker lists the new weights from now on
    st.rerun()


def adapt_results() -> None:
    """The before/after table of this session's last adaptation and a button to use it."""
    from core.adapt import table

    name = state.adapted_weights()
    if name is None:
        return
    with common.user_errors(f"Could not read the card of {name}"):
        card = cache.weight_card(name)
        summary = card["adapt"]
        st.success(
            f"Wrote **{name}** ({len(summary['frames']['adapt'])} frames adapted on, "
            f"{len(summary['frames']['holdout'])} held out, {card.get('total_time_s', 0):.0f} s). "
            "It is in the weights picker now."
        )
        st.caption(
            "On the held-out frames of your line (obstacles pasted the FishyRails way): F1_best "
            "over the (K, θ) grid; 'picked' is the setting the new card uses (the best F1 among "
            f"the settings shown, with 95 % confidence, to flag at most {CLEAN_FLAG_TARGET:.0%} "
            f"of the clean crops, then the most cautious within {SETTING_TOLERANCE} of it), with "
            "its F1 and clean crops flagged; then F1 and clean crops flagged at the base card's "
            "default."
        )
        st.dataframe(table(summary["before"], summary["after"]), hide_index=True)
        proposer = summary.get("railmask") or {}
        if "after" in proposer:
            used = "proposes this detector's masks" if card.get("proposer") else "is not used"
            st.caption(
                f"Rail-mask proposer on the held-out frames: IoU {proposer['before']['iou']:.3f} "
                f"-> {proposer['after']['iou']:.3f}; the adapted one {used}."
            )
        elif proposer:
            st.caption(f"Rail-mask proposer not fine-tuned: {proposer['skipped']}.")
        # A callback: it runs before the sidebar's picker is drawn on the next run.
        st.button(f"Use {name}", key=state.TRAIN_USE, on_click=state.use_weights, args=(name,))


def adapt_to_uploads(base: str) -> None:
    """The Detect page's quick adaptation: 5-20 photos of one's own line, masks proposed.

    The photos are written as frames under the runs folder and adapted on like a Train-page
    folder (rail masks from the proposer, 200 steps); progress and the before/after table show
    here, and the new weights join the picker.
    """
    import time

    from core.adapt import write_uploaded_frames

    title = "Adapt the detector to these photos (5-20 photos of your line, a few minutes)"
    with st.expander(title):
        st.caption(
            "Upload obstacle-free photos of your line. Their rail masks are proposed (check a few "
            "on this page first: a wrong mask teaches the wrong track), crops are cut along the "
            "track, synthetic obstacles pasted onto them, and the selected weights fine-tuned; a "
            "quarter of the photos is held out to pick K and theta and to show before/after."
        )
        photos = st.file_uploader(
            "Photos of your line",
            type=common.PHOTO_TYPES,
            accept_multiple_files=True,
            key=state.ADAPT_UPLOADS,
        )
        busy = state.adaptation_job() is not None or state.running_adaptation() is not None
        start = st.button(
            f"Adapt {base} to these photos",
            disabled=busy or not photos,
            key=state.ADAPT_UPLOADS_START,
        )
        if start:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            folder = state.runs_root() / f"photos-{stamp}"
            with common.user_errors("Could not use the photos"):
                write_uploaded_frames([(p.name, p.getvalue()) for p in photos], folder)
            try:
                state.start_adaptation(
                    folder, f"{base}_photos_{stamp}", base=base, steps=200, propose=True, world=True
                )
            except (state.TrainingBusy, OSError) as err:
                st.error(str(err))
                return
            st.rerun()
        adapt_monitor()
        adapt_results()
