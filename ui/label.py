"""The Label page's widgets: folder and image pickers, the mask editor, save / navigate, exports.

Every stroke, polygon, box or rail point drawn on the canvas is applied to the draft as soon as the
canvas sends it (one undo step each) and the canvas starts empty again over the updated masks, so
nothing waits on the canvas to be lost by a rerun: saving, navigating, changing the opacity or the
tool all work on the draft. Saving goes through `core.label.LabelFolder.save`, whose version check
refuses to overwrite another annotator's save; the page then offers to reload or to save a copy.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import streamlit as st
from streamlit.delta_generator import DeltaGenerator

from core.label import STATUS_TEXT, LabelConflict, LabelDraft, LabelEntry, LabelFolder
from ui import cache, common, state

# (canvas drawing mode, ink) per tool; the inks are `core.mask_edit.LABEL_INKS`.
_TOOLS = {
    "Rail brush: add": ("freedraw", "ADD_COLOUR"),
    "Rail brush: erase": ("freedraw", "ERASE_COLOUR"),
    "Rail polygon: add": ("polygon", "ADD_COLOUR"),
    "Rail polygon: subtract": ("polygon", "ERASE_COLOUR"),
    "Left rail: click points": ("point", "LEFT_RAIL_COLOUR"),
    "Right rail: click points": ("point", "RIGHT_RAIL_COLOUR"),
    "Obstacle box": ("rect", "OBSTACLE_COLOUR"),
    "Obstacle brush: add": ("freedraw", "OBSTACLE_COLOUR"),
    "Obstacle brush: erase": ("freedraw", "OBSTACLE_ERASE_COLOUR"),
}
_STATUS_ICON = {"none": "○", "rail": "◐", "rail+obstacle": "●"}
SHORTCUTS = {
    "save": "S",
    "next": "N",
    "previous": "P",
    "overlay": "O",
    "undo": "Z",
    "redo": "Y",
    "fill": "F",
}


def _relative(root: Path, folder: Path) -> str:
    return "." if folder == root else folder.relative_to(root).as_posix()


# ---------------------------------------------------------------------------------------------
# Folder and image


def folder_picker() -> LabelFolder | None:
    """Pick (or type) a folder of images under the data root; refuses anything outside it."""
    from core.io.images import ImageError

    root = common.data_root()
    pending = state.take_label_pending_folder()
    if pending is not None:
        st.session_state[state.LABEL_FOLDER] = pending
    options = cache.label_folders(str(root))
    current = st.session_state.get(state.LABEL_FOLDER)
    if current and current not in options:
        options = [*options, current]
    chosen = st.selectbox(
        f"Folder of images, under the data root {root}",
        options,
        index=None,
        key=state.LABEL_FOLDER,
        placeholder="Pick a folder, or type its path",
        accept_new_options=True,
        help="Labels are written beside the images in the seed's folder format: NAME_mask.png, "
        "NAME_obstacle.png, NAME.txt. Earlier versions go to the folder's .history.",
    )
    if not chosen:
        if not options:
            st.info(f"No folder with images under {root} yet: copy images into a folder there.")
        return None
    try:
        return LabelFolder(root, chosen)
    except ImageError as err:
        st.error(str(err))
        return None


def image_picker(folder: LabelFolder) -> tuple[list[LabelEntry], str] | None:
    """The folder's images with their status and the progress; returns them and the chosen one."""
    with common.user_errors("Could not list the folder"):
        entries = cache.label_entries(folder)
    if not entries:
        st.info(f"No images in {folder.path}.")
        return None
    names = [e.name for e in entries]
    status = {e.name: e.status for e in entries}
    labelled = sum(e.is_labelled for e in entries)
    st.progress(labelled / len(entries), text=f"{labelled} of {len(entries)} images labelled")
    current = state.label_current_image(folder.path)
    if current not in names:
        # Start at the first image without a mask (or the first one when all are done).
        current = next((e.name for e in entries if not e.is_labelled), names[0])
    version = zlib.crc32(repr((current, sorted(status.items()))).encode())
    name = st.selectbox(
        "Image",
        names,
        index=names.index(current),
        key=state.label_image_key(f"{version:08x}"),
        format_func=lambda n: f"{_STATUS_ICON[status[n]]} {n}: {STATUS_TEXT[status[n]]}",
        help="○ no mask, ◐ rail mask, ● rail mask + obstacles. Changing image saves this one.",
    )
    state.set_label_current_image(folder.path, name)
    with st.expander("Every image and its status"):
        st.dataframe(
            [{"image": e.image_path.name, "status": STATUS_TEXT[e.status]} for e in entries],
            hide_index=True,
            width="stretch",
        )
    return entries, name


def _save(folder: LabelFolder, draft: LabelDraft) -> bool:
    """Save the draft; on a conflict remember the message for `conflict_panel`. True if saved."""
    from core.io.images import ImageError

    try:
        draft.save(folder)
    except LabelConflict as err:
        state.set_label_conflict(str(err))
        return False
    except (ImageError, ValueError, OSError) as err:
        st.error(f"Could not save {draft.name}: {err}")
        return False
    state.set_label_conflict(None)
    state.set_label_notice(f"Saved {draft.name} ({STATUS_TEXT[_status(draft)]}).")
    return True


def _status(draft: LabelDraft) -> str:
    if not draft.rail_mask.any():
        return "none"
    return "rail+obstacle" if draft.obstacle_mask.any() else "rail"


def current_draft(folder: LabelFolder, name: str) -> LabelDraft:
    """The draft of `name`, loading it from disk when the image (or folder) changed.

    Unsaved edits of the previous image are saved first. If that save is refused (another
    annotator saved it meanwhile), the pickers go back to it and the conflict is shown.
    """
    from core.io.images import ImageError

    draft = state.label_draft()
    if draft is not None and draft.folder == folder.path and draft.name == name:
        return draft
    if draft is not None and draft.is_dirty:
        root = common.data_root()
        try:
            previous = LabelFolder(root, draft.folder)
        except ImageError as err:
            st.error(f"The unsaved edits of {draft.name} cannot be saved any more: {err}")
            previous = None
        if previous is not None and not _save(previous, draft):
            state.set_label_pending_folder(_relative(root, draft.folder))
            state.set_label_current_image(draft.folder, draft.name)
            st.rerun()
    with common.user_errors(f"Could not open {name}"):
        sample = folder.load(name)
    draft = LabelDraft.from_loaded(folder.path, sample)
    state.set_label_draft(draft)
    return draft


def draft_image(folder: LabelFolder, draft: LabelDraft) -> np.ndarray:
    """The image the draft labels ((H, W, 3) uint8)."""
    with common.user_errors(f"Could not read {draft.name}"):
        return cache.label_image(folder, draft.name)


def conflict_panel(folder: LabelFolder, draft: LabelDraft) -> None:
    """After a refused save: say so, and offer to reload their version or save ours as a copy."""
    message = state.label_conflict()
    if message is None:
        return
    st.error(message)
    reload_col, copy_col = st.columns(2)
    if reload_col.button("Reload from disk (drop my edits)", key=state.LABEL_RELOAD):
        state.set_label_conflict(None)
        state.set_label_draft(None)
        st.rerun()
    if copy_col.button("Save mine as a copy", key=state.LABEL_SAVE_COPY):
        with common.user_errors("Could not save a copy"):
            copy = draft.save_copy(folder)
        state.set_label_conflict(None)
        state.set_label_draft(None)  # show the other annotator's version of this image
        state.set_label_notice(
            f"Your labels were saved as a new image {copy}; reloaded {draft.name}."
        )
        st.rerun()


# ---------------------------------------------------------------------------------------------
# Editor


def _css(ink: str) -> str:
    from core import mask_edit

    return mask_edit.css_colour(getattr(mask_edit, ink))


def _side(rgb: tuple[int, int, int] | None, ink: str) -> str:
    from core import mask_edit

    if rgb is None:
        return "left" if ink == "LEFT_RAIL_COLOUR" else "right"
    left = sum((a - b) ** 2 for a, b in zip(rgb, mask_edit.LEFT_RAIL_COLOUR, strict=True))
    right = sum((a - b) ** 2 for a, b in zip(rgb, mask_edit.RIGHT_RAIL_COLOUR, strict=True))
    return "left" if left <= right else "right"


def _reprojected_mask(shape: tuple[int, int]) -> tuple[np.ndarray | None, str]:
    """The mask the Reproject page handed over ("Use in Label") if it fits, and a help text."""
    handed = state.reprojected_for_label()
    if handed is None:
        return None, "Make one on the Reproject page and press 'Use in Label' there."
    height, width = handed.mask.shape
    if handed.mask.shape != shape:
        return None, (
            f"The reprojected mask is {width}x{height}; this image is {shape[1]}x{shape[0]}."
        )
    source = f" (drawn over {handed.name})" if handed.name else ""
    return (handed.mask > 0).astype(np.uint8), f"The Reproject page's rail mask{source}; undoable."


def editor(draft: LabelDraft, image: np.ndarray) -> bool:
    """The canvas with the tools; applies what was drawn to the draft.

    Returns:
        True when something was drawn or the draft changed: the caller reruns the page
        (`refresh`) after handling the buttons of this run, so a click that arrived together
        with a stroke is not lost.
    """
    from PIL import Image
    from streamlit_drawable_canvas import st_canvas

    from core import mask_edit

    tools_col, canvas_col = st.columns([1, 3])
    with tools_col:
        tool = st.radio("Tool", list(_TOOLS), key=state.LABEL_TOOL)
        brush = st.slider("Brush size (canvas px)", 2, 80, 20, key=state.LABEL_BRUSH)
        opacity = st.slider("Mask opacity", 0.0, 1.0, 0.45, step=0.05, key=state.LABEL_OPACITY)
        st.caption(
            "Blue: rail mask, red: obstacle mask. Every stroke is applied at once (undo takes it "
            "back). Polygon: click the corners, then the first corner to close. Fill between "
            "rails: click two or more points along each rail, then 'Fill between rails'."
        )
    mode, ink = _TOOLS[tool]
    size = mask_edit.canvas_size(draft.shape)
    shown_opacity = opacity if state.label_overlay_shown() else 0.0
    with common.user_errors("Could not draw the image"):
        background = cache.label_canvas_background(
            image,
            draft.layers,
            tuple(draft.left_rail),
            tuple(draft.right_rail),
            size,
            shown_opacity,
        )
    with canvas_col, st.container(key=state.LABEL_CANVAS_BOX):
        result = st_canvas(
            fill_color=_css(ink),
            stroke_width=brush if mode == "freedraw" else 2,
            stroke_color=_css(ink),
            background_image=Image.fromarray(background),
            update_streamlit=True,
            width=size[0],
            height=size[1],
            drawing_mode=mode,
            point_display_radius=4,
            return_image_data=True,
            key=state.label_canvas_key(),
        )
    fit = mask_edit.CanvasFit.from_component(result.background_fit, size, draft.shape)
    raster = result.image_data
    drawn = bool(mask_edit.painted_layers(raster))
    changed = draft.apply_canvas(raster, fit) if drawn else False
    for x, y, rgb in mask_edit.canvas_points(result.json_data):
        [[image_x, image_y]] = mask_edit.canvas_to_image(np.array([[x, y]]), fit)
        draft.add_rail_point(_side(rgb, ink), (image_x, image_y))
        drawn = changed = True
    if drawn:
        state.next_label_canvas()  # the drawing is in the draft now: start an empty canvas
    with canvas_col:
        changed |= _edit_buttons(draft, image)
    return changed or drawn


def _edit_buttons(draft: LabelDraft, image: np.ndarray) -> bool:
    left, right = len(draft.left_rail), len(draft.right_rail)
    st.caption(f"Rail points: {left} on the left rail, {right} on the right rail.")
    undo_col, redo_col, fill_col, clear_col = st.columns(4)
    changed = False
    if undo_col.button(
        "Undo",
        key=state.LABEL_UNDO,
        disabled=not draft.history.can_undo,
        shortcut=SHORTCUTS["undo"],
        width="stretch",
    ):
        changed |= draft.undo()
    if redo_col.button(
        "Redo",
        key=state.LABEL_REDO,
        disabled=not draft.history.can_redo,
        shortcut=SHORTCUTS["redo"],
        width="stretch",
    ):
        changed |= draft.redo()
    if fill_col.button(
        "Fill between rails",
        key=state.LABEL_FILL_RAILS,
        shortcut=SHORTCUTS["fill"],
        width="stretch",
    ):
        try:
            changed |= draft.fill_between_rails()
        except ValueError as err:
            st.error(str(err))
    if clear_col.button("Clear rail points", key=state.LABEL_CLEAR_POINTS, width="stretch"):
        draft.clear_rail_points()
        changed = True
    propose_col, reprojected_col, obstacle_col = st.columns(3)
    if propose_col.button(
        "Pre-label: rail-mask network",
        key=state.LABEL_PRELABEL,
        width="stretch",
        help="Replace the rail mask by the proposer's (core.detect.propose_rail_mask); undoable.",
    ):
        with common.user_errors("Could not propose a rail mask"):
            changed |= draft.commit(rail_mask=cache.propose_mask(image))
    reprojected, reprojected_help = _reprojected_mask(draft.shape)
    if reprojected_col.button(
        "Pre-label: reprojected mask",
        key=state.LABEL_PRELABEL_REPROJECTED,
        disabled=reprojected is None,
        width="stretch",
        help=reprojected_help,
    ):
        changed |= draft.commit(rail_mask=reprojected)
    if obstacle_col.button("Clear obstacles", key=state.LABEL_CLEAR_OBSTACLE, width="stretch"):
        changed |= draft.commit(obstacle_mask=np.zeros(draft.shape, np.uint8))
    return changed


# ---------------------------------------------------------------------------------------------
# Save, navigate, export


def actions(
    place: DeltaGenerator, folder: LabelFolder, draft: LabelDraft, entries: list[LabelEntry]
) -> None:
    """Save, previous / next (each saves first) and the overlay toggle, with keyboard shortcuts.

    Drawn into `place` (a container above the editor) but run after it, so the canvas's last
    stroke is in the draft before anything is saved.
    """
    names = [e.name for e in entries]
    index = names.index(draft.name) if draft.name in names else 0
    notice = state.take_label_notice()
    with place:
        if notice:
            st.success(notice)
        prev_col, save_col, next_col, overlay_col, status_col = st.columns([1, 1, 1, 1, 2])
        go_back = prev_col.button(
            "Previous",
            key=state.LABEL_PREVIOUS,
            disabled=index == 0,
            shortcut=SHORTCUTS["previous"],
            width="stretch",
        )
        save = save_col.button(
            "Save",
            type="primary",
            key=state.LABEL_SAVE,
            shortcut=SHORTCUTS["save"],
            width="stretch",
        )
        go_on = next_col.button(
            "Next",
            key=state.LABEL_NEXT,
            disabled=index >= len(names) - 1,
            shortcut=SHORTCUTS["next"],
            width="stretch",
        )
        overlay = overlay_col.button(
            "Hide masks" if state.label_overlay_shown() else "Show masks",
            key=state.LABEL_TOGGLE_OVERLAY,
            shortcut=SHORTCUTS["overlay"],
            width="stretch",
        )
        rail_px, obstacle_px = int(draft.rail_mask.sum()), int(draft.obstacle_mask.sum())
        status_col.caption(
            ("Unsaved changes. " if draft.is_dirty else "Saved. ")
            + f"Rail mask {rail_px} px, obstacles {obstacle_px} px. Keys: "
            + ", ".join(f"{key} {what}" for what, key in SHORTCUTS.items())
            + ". Previous / Next / picking another image save first."
        )
    if overlay:
        state.toggle_label_overlay()
        st.rerun()
    if save:
        _save(folder, draft)
        st.rerun()
    if go_back or go_on:
        if draft.is_dirty and not _save(folder, draft):
            st.rerun()  # stay: the conflict panel says what happened
        target = names[index - 1] if go_back else names[index + 1]
        state.set_label_current_image(folder.path, target)
        st.rerun()


def refresh(changed: bool) -> None:
    """Rerun the page when the editor changed the draft (new masks under a fresh canvas)."""
    if changed:
        st.rerun()


def exports(folder: LabelFolder) -> None:
    """Download the folder as a zip (folder format, no history) or as COCO JSON (RLE masks)."""
    from core.label import coco_json, zip_bytes

    st.subheader("Export")
    zip_col, coco_col = st.columns(2)
    stem = folder.path.name or "labels"
    zip_col.download_button(
        "Download zip (images, masks, txt)",
        lambda: zip_bytes(folder),
        file_name=f"{stem}.zip",
        mime="application/zip",
        on_click="ignore",
        width="stretch",
    )
    coco_col.download_button(
        "Download COCO JSON (RLE masks)",
        lambda: coco_json(folder),
        file_name=f"{stem}_coco.json",
        mime="application/json",
        on_click="ignore",
        width="stretch",
    )
    st.caption("Only saved labels are exported: save first.")
