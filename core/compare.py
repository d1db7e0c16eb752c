"""Local and global detectors side by side on one image: the panels, swipe, blink and the sheet.

The global method (paper §III-B) reconstructs an obstacle-free image with an auto-encoder and lets
PatchDiff say where image and reconstruction differ in meaning; the local method (§III-A) scores
the image alone. This module lays them out for comparison, at one scale:

    Input        | reconstruction of AE 1 | reconstruction of AE 2 | ...
    local map    | PatchDiff map on AE 1  | PatchDiff map on AE 2  | ...

Every map is localised at one shared (K_d, θ) and drawn with its detections. `sheet` puts the
grid on one image with a title strip per panel. Nothing here runs a network: the caller hands in
reconstructions and anomaly maps (`reconstruct_image`, `patchdiff_map` are the thin calls it
makes), so the app can cache them per image and redo only the localisation when K_d or θ moves.
Images are (H, W, 3) uint8 RGB; x is the column and y the row.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:
    from core.detect.localise import Localisation

# The paper's four auto-encoders and the PatchDiff trained on each (shipped names, in its order).
AUTOENCODERS: tuple[str, ...] = ("ae_mse", "ae_ssim", "ae_gan", "ae_gan_hist")
PATCHDIFFS: dict[str, str] = {f"patchdiff_{ae.removeprefix('ae_')}": ae for ae in AUTOENCODERS}
EXPECTED_GLOBAL: tuple[str, ...] = AUTOENCODERS + tuple(PATCHDIFFS)
PAPER_LABELS: dict[str, str] = {
    "ae_mse": "MSE AE",
    "ae_ssim": "SSIM AE",
    "ae_gan": "GAN AE",
    "ae_gan_hist": "GAN + histogram AE",
    "patchdiff_mse": "PatchDiff on the MSE AE",
    "patchdiff_ssim": "PatchDiff on the SSIM AE",
    "patchdiff_gan": "PatchDiff on the GAN AE",
    "patchdiff_gan_hist": "PatchDiff on the GAN + histogram AE",
}
_PATCHDIFF_OF = {ae: pd for pd, ae in PATCHDIFFS.items()}

# Sheet geometry, px. A title strip holds two lines: the weights name and what the panel shows.
GAP_PX = 8
TITLE_PX = 36
HEADER_PX = 28
_TITLE_FONT_PX = 13
_HEADER_FONT_PX = 15
_BACKGROUND = (255, 255, 255)
_PLACEHOLDER = (228, 230, 236)
_TEXT = (0, 0, 0)
_SUBTEXT = (70, 70, 70)

PanelKind = Literal["input", "reconstruction", "map", "placeholder"]


# ---------------------------------------------------------------------------------------------
# Which detectors to compare


def is_autoencoder_card(card: Mapping[str, Any]) -> bool:
    """True for an auto-encoder's card (``model = "autoencoder"``)."""
    return card.get("model") == "autoencoder"


def is_patchdiff_card(card: Mapping[str, Any]) -> bool:
    """True for a PatchDiff card: a scoring network that names the auto-encoder it compares with."""
    return bool(card.get("autoencoder")) and not is_autoencoder_card(card)


def is_global_card(card: Mapping[str, Any]) -> bool:
    """True for the cards the comparison uses besides the local detector's."""
    return is_autoencoder_card(card) or is_patchdiff_card(card)


def _paper_order(names: Sequence[str]) -> list[str]:
    """Shipped names in the paper's order, then any others (a user's) alphabetically."""
    rank = {name: index for index, name in enumerate(EXPECTED_GLOBAL)}
    return sorted(names, key=lambda name: (rank.get(name, len(rank)), name))


@dataclass(frozen=True, slots=True)
class ComparePlan:
    """Which networks a comparison shows, and which it cannot.

    Attributes:
        local: the local detector's weights name, or None.
        autoencoders: auto-encoder weights whose reconstructions are shown, paper order first.
        patchdiffs: (PatchDiff weights, the auto-encoder it compares with) pairs, in order.
        missing: the paper's global weights (`EXPECTED_GLOBAL`) that are not installed.
        unusable: (weights name, why) for installed weights that cannot be shown.
    """

    local: str | None
    autoencoders: tuple[str, ...] = ()
    patchdiffs: tuple[tuple[str, str], ...] = ()
    missing: tuple[str, ...] = ()
    unusable: tuple[tuple[str, str], ...] = ()

    @property
    def weight_names(self) -> tuple[str, ...]:
        """Every weights name the comparison loads (local first)."""
        local = (self.local,) if self.local else ()
        return local + self.autoencoders + tuple(name for name, _ in self.patchdiffs)

    @property
    def map_names(self) -> tuple[str, ...]:
        """The detectors whose anomaly maps are shown: the local one, then each PatchDiff."""
        local = (self.local,) if self.local else ()
        return local + tuple(name for name, _ in self.patchdiffs)

    def columns(self) -> list[tuple[str | None, str | None]]:
        """(auto-encoder, PatchDiff) per grid column after the first.

        A PatchDiff sits under its auto-encoder's reconstruction; an auto-encoder without one has
        None below it, and a second PatchDiff on the same auto-encoder gets a column of its own
        with None above it.
        """
        columns: list[tuple[str | None, str | None]] = []
        for autoencoder in self.autoencoders:
            on_it = [name for name, ae in self.patchdiffs if ae == autoencoder]
            columns.append((autoencoder, on_it[0] if on_it else None))
            columns += [(None, name) for name in on_it[1:]]
        return columns

    def without(self, failures: Mapping[str, str]) -> ComparePlan:
        """This plan less the weights that failed to load (name -> message), and what needs them.

        A failed auto-encoder takes the PatchDiffs compared with it along.
        """
        if not failures:
            return self
        dropped_aes = {name for name in self.autoencoders if name in failures}
        unusable = list(self.unusable) + [
            (name, failures[name]) for name in self.weight_names if name in failures
        ]
        patchdiffs = []
        for name, autoencoder in self.patchdiffs:
            if name in failures:
                continue
            if autoencoder in dropped_aes:
                unusable.append((name, f"its auto-encoder {autoencoder} could not be loaded"))
                continue
            patchdiffs.append((name, autoencoder))
        return replace(
            self,
            local=None if self.local in failures else self.local,
            autoencoders=tuple(name for name in self.autoencoders if name not in dropped_aes),
            patchdiffs=tuple(patchdiffs),
            unusable=tuple(unusable),
        )


def plan_comparison(cards: Mapping[str, Mapping[str, Any]], local: str | None) -> ComparePlan:
    """Decide what to compare from the installed weights' cards.

    Args:
        cards: weights name -> card, for any installed weights (local cards are ignored: the local
            detector is `local`).
        local: the local detector's weights name, or None when there is none.

    Returns:
        The plan: every auto-encoder, every PatchDiff whose auto-encoder is installed, the paper's
        global weights that are missing, and the PatchDiffs that cannot run (auto-encoder absent).
    """
    autoencoders = _paper_order([n for n, c in cards.items() if is_autoencoder_card(c)])
    patchdiffs, unusable = [], []
    for name in _paper_order([n for n, c in cards.items() if is_patchdiff_card(c)]):
        autoencoder = str(cards[name]["autoencoder"])
        if autoencoder in autoencoders:
            patchdiffs.append((name, autoencoder))
        else:
            unusable.append((name, f"needs the auto-encoder {autoencoder}, which is not installed"))
    missing = tuple(name for name in EXPECTED_GLOBAL if name not in cards)
    return ComparePlan(local, tuple(autoencoders), tuple(patchdiffs), missing, tuple(unusable))


# ---------------------------------------------------------------------------------------------
# Network calls (thin: the caller caches their results)


def reconstruct_image(autoencoder: Any, image: np.ndarray) -> np.ndarray:
    """The auto-encoder's obstacle-free reconstruction of one image.

    Args:
        autoencoder: `core.models.autoencoder.AutoEncoder` in eval mode.
        image: (H, W, 3) uint8 RGB, any size (padded for the network and cropped back).

    Returns:
        (H, W, 3) uint8.
    """
    from core.detect.reconstruction import reconstruct_batch

    return reconstruct_batch(autoencoder, _check_image(image)[None])[0]


def patchdiff_map(detector: Any, image: np.ndarray, reconstruction: np.ndarray) -> np.ndarray:
    """PatchDiff's anomaly map of `image` against a reconstruction computed beforehand.

    The same map as ``detector.score(image).anomaly_map`` for a crop-sized image, without running
    the auto-encoder again.

    Args:
        detector: a `core.detect.reconstruction.PatchDiffDetector`.
        image: (H, W, 3) uint8.
        reconstruction: (H, W, 3) uint8, by the auto-encoder the detector's card names.

    Returns:
        (H, W) float32 s in [0, 1], not masked by the rail mask.
    """
    image = _check_image(image)
    if np.asarray(reconstruction).shape != image.shape:
        raise ValueError(
            f"reconstruction shape {np.asarray(reconstruction).shape} differs from the image's "
            f"{image.shape}"
        )
    if not callable(getattr(detector, "compare", None)):
        raise ValueError(f"{getattr(detector, 'name', detector)!r} is not a PatchDiff detector")
    return detector.compare(image[None], np.asarray(reconstruction)[None])[0]


def needs_crop(shape: tuple[int, ...]) -> bool:
    """True when an image of this (H, W, ...) shape is larger than a crop (> 512 px a side).

    The auto-encoders reconstruct crops (they were trained on 224 px ones); a full frame is
    compared on one crop along its track (`track_crops`, `cut_pair`).
    """
    from core.detect.tiling import TilingConfig

    return max(shape[:2]) > TilingConfig().whole_max_side


def track_crops(rail_mask: np.ndarray) -> list:
    """The crops a frame is scored in, along every track, ego track first, each near -> far.

    Args:
        rail_mask: (H, W) {0, 1}.

    Returns:
        list of `core.data.crops.CropBox` (empty when the mask has no track to follow).
    """
    from core.detect.tiling import crop_boxes_all_tracks

    return crop_boxes_all_tracks(rail_mask)


def cut_pair(
    image: np.ndarray, rail_mask: np.ndarray, box: Any, side_px: int = 224
) -> tuple[np.ndarray, np.ndarray]:
    """Cut one crop box out of an image and its rail mask, at the networks' scale.

    Args:
        image: (H, W, 3) uint8.
        rail_mask: (H, W) {0, 1}.
        box: a `CropBox` or (left, top, right, bottom), exclusive.
        side_px: side of the result (the training crops' 224 px).

    Returns:
        (side, side, 3) uint8 image (area-averaged) and (side, side) uint8 {0, 1} mask (nearest).
    """
    from core.data.crops import cut_crop

    crop = cut_crop(_check_image(image), box, side_px)
    mask = cut_crop((np.asarray(rail_mask) != 0).astype(np.uint8), box, side_px, nearest=True)
    return crop, mask


# ---------------------------------------------------------------------------------------------
# Panels


@dataclass(frozen=True, slots=True)
class Panel:
    """One cell of the comparison grid.

    Attributes:
        title: the weights name ("Input" for the image).
        subtitle: what the panel shows, or why it is empty.
        kind: "input", "reconstruction", "map" or "placeholder" (nothing to show).
        image: (H, W, 3) uint8, the same shape in every panel of a grid; None for a placeholder.
    """

    title: str
    subtitle: str
    kind: PanelKind
    image: np.ndarray | None = field(default=None, repr=False)


def map_panel_image(
    anomaly_map: np.ndarray, rail_mask: np.ndarray, localisation: Localisation, opacity: float = 0.5
) -> np.ndarray:
    """An anomaly map with its detections: grey s, tinted ρ_θ, region boxes and the centroid.

    Args:
        anomaly_map: (H, W) float in [0, 1].
        rail_mask: (H, W) {0, 1}; off-rail pixels are drawn blue-grey (ignored).
        localisation: `core.detect.localise.localise` of this map.
        opacity: tint of ρ_θ in [0, 1].

    Returns:
        (H, W, 3) uint8 (see `core.viz.anomaly_visual` and `core.viz.detection_overlay`).
    """
    from core import viz

    return viz.detection_overlay(viz.anomaly_visual(anomaly_map, rail_mask), localisation, opacity)


def detection_summary(localisation: Localisation) -> str:
    """One line on what a map found: "2 regions, peak 0.83" or "nothing above theta (peak 0.41)"."""
    peak = localisation.max_density
    if not localisation.found:
        return f"nothing above theta (peak {peak:.2f})"
    count = len(localisation.regions)
    return f"{count} region{'s' if count != 1 else ''}, peak {peak:.2f}"


@dataclass(frozen=True, slots=True)
class Comparison:
    """The comparison grid at one (K_d, θ).

    Attributes:
        rows: two rows of equal length: input and reconstructions, then the maps.
        localisations: detector name -> its `Localisation`, for every map shown (local first).
        density_kernel: K_d, px.
        threshold: θ.
        local: the local detector's name (None without one).
    """

    rows: tuple[tuple[Panel, ...], ...]
    localisations: dict[str, Localisation] = field(repr=False)
    density_kernel: int
    threshold: float
    local: str | None = None

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, columns) of the grid."""
        return len(self.rows), len(self.rows[0])

    def summary(self) -> list[dict[str, Any]]:
        """One row per map for a table: detector, found, regions, peak density, centroid."""
        rows = []
        for name, found in self.localisations.items():
            rows.append(
                {
                    "detector": name,
                    "method": "local"
                    if name == self.local
                    else PAPER_LABELS.get(name, "PatchDiff"),
                    "found": found.found,
                    "regions": len(found.regions),
                    "peak density": round(found.max_density, 3),
                    "centroid (x, y)": "" if found.centroid_xy is None else str(found.centroid_xy),
                }
            )
        return rows


def _placeholder(title: str, subtitle: str) -> Panel:
    return Panel(title, subtitle, "placeholder")


def build_comparison(
    image: np.ndarray,
    rail_mask: np.ndarray,
    plan: ComparePlan,
    reconstructions: Mapping[str, np.ndarray],
    anomaly_maps: Mapping[str, np.ndarray],
    density_kernel: int,
    threshold: float,
    opacity: float = 0.5,
) -> Comparison:
    """Localise every map at (K_d, θ) and lay out the grid (see the module docstring).

    Args:
        image: (H, W, 3) uint8, the compared image.
        rail_mask: (H, W) {0, 1}, the rail mask E.
        plan: what to show (`plan_comparison`).
        reconstructions: auto-encoder name -> (H, W, 3) uint8, for each of `plan.autoencoders`.
        anomaly_maps: detector name -> (H, W) float in [0, 1], for each of `plan.map_names`.
        density_kernel: K_d, odd, px (shared by every map).
        threshold: θ in [0, 1) (shared).
        opacity: tint of the detections on the maps.

    Returns:
        The `Comparison`; every panel image has the input's shape.

    Raises:
        ValueError: a reconstruction or map of another size, or one missing.
    """
    from core.detect.localise import localise
    from core.detect.reconstruction import flat_colour_l1

    image = _check_image(image)
    shape = image.shape[:2]
    localisations: dict[str, Localisation] = {}

    def map_panel(name: str) -> Panel:
        values = _lookup(anomaly_maps, name, "anomaly map")
        if values.shape != shape:
            raise ValueError(f"the anomaly map of {name} is {values.shape}, the image {shape}")
        found = localise(values, rail_mask, density_kernel, threshold)
        localisations[name] = found
        panel = map_panel_image(values, rail_mask, found, opacity)
        return Panel(name, detection_summary(found), "map", panel)

    height, width = shape
    flat = None  # the flat-colour bar of every reconstruction caption, computed once
    top = [Panel("Input", f"{width} x {height} px", "input", image)]
    bottom = [map_panel(plan.local) if plan.local else _placeholder("local", "no local weights")]
    for autoencoder, patchdiff in plan.columns():
        if autoencoder is None:
            top.append(_placeholder("", "its auto-encoder's reconstruction is to the left"))
        else:
            rebuilt = _lookup(reconstructions, autoencoder, "reconstruction")
            if rebuilt.shape != image.shape:
                raise ValueError(
                    f"the reconstruction of {autoencoder} is {rebuilt.shape}, the image "
                    f"{image.shape}"
                )
            label = PAPER_LABELS.get(autoencoder, "auto-encoder")
            if flat is None:
                flat = flat_colour_l1(image)
            caption = reconstruction_subtitle(label, image, rebuilt, flat)
            top.append(Panel(autoencoder, caption, "reconstruction", rebuilt))
        if patchdiff is not None:
            bottom.append(map_panel(patchdiff))
        else:
            expected = _PATCHDIFF_OF.get(autoencoder or "")
            if expected is not None:
                bottom.append(_placeholder(expected, "not installed yet"))
            else:
                bottom.append(_placeholder("PatchDiff", f"none trained on {autoencoder} yet"))
    rows = (tuple(top), tuple(bottom))
    return Comparison(rows, localisations, density_kernel, threshold, plan.local)


def reconstruction_subtitle(
    label: str, image: np.ndarray, reconstruction: np.ndarray, flat: float | None = None
) -> str:
    """A reconstruction panel's caption: its mean |x - x̂| beside a flat field of the mean colour.

    The flat field keeps no layout, so a reconstruction scoring above it shows nothing of the
    scene; both are RGB / 255 in [0, 1]. `flat` is `flat_colour_l1(image)` when the caller has
    it already (one image, several reconstructions), else it is computed here.
    """
    from core.detect.reconstruction import flat_colour_l1, reconstruction_l1

    error = reconstruction_l1(image, reconstruction)
    flat = flat_colour_l1(image) if flat is None else flat
    return f"{label} reconstruction, error {error:.3f} (flat colour {flat:.3f})"


def _lookup(values: Mapping[str, np.ndarray], name: str, what: str) -> np.ndarray:
    if name not in values:
        raise ValueError(f"no {what} given for {name}")
    return np.asarray(values[name])


def _check_image(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {arr.shape} {arr.dtype}")
    return arr


# ---------------------------------------------------------------------------------------------
# Swipe and blink


def swipe(
    image: np.ndarray, reconstruction: np.ndarray, fraction: float, divider_px: int = 0
) -> np.ndarray:
    """The input on the left, the reconstruction on the right, split at a fraction of the width.

    Args:
        image: (H, W, 3) uint8.
        reconstruction: (H, W, 3) uint8.
        fraction: in [0, 1]; columns x < round(fraction * W) come from `image`, the rest from
            `reconstruction` (0: all reconstruction, 1: all input).
        divider_px: width of a white line centred on the split (columns
            split - divider_px // 2 ... + divider_px - 1, clipped); 0 draws none, and none is drawn
            at either edge.

    Returns:
        (H, W, 3) uint8.
    """
    image, reconstruction = _check_pair(image, reconstruction)
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    width = image.shape[1]
    split = round(fraction * width)
    out = reconstruction.copy()
    out[:, :split] = image[:, :split]
    if divider_px > 0 and 0 < split < width:
        start = max(0, split - divider_px // 2)
        out[:, start : min(width, start + divider_px)] = 255
    return out


def blink_gif(image: np.ndarray, reconstruction: np.ndarray, period_ms: int = 700) -> bytes:
    """An endless animated GIF alternating input and reconstruction (a blink comparator).

    GIF holds 256 colours per frame (adaptive palette): fine for spotting what the auto-encoder
    left out, not for measuring colours; the swipe view is exact.

    Args:
        image: (H, W, 3) uint8.
        reconstruction: (H, W, 3) uint8.
        period_ms: how long each frame shows.

    Returns:
        GIF bytes with two frames, looping forever.
    """
    import io

    from PIL import Image

    image, reconstruction = _check_pair(image, reconstruction)
    if period_ms <= 0:
        raise ValueError(f"period_ms must be > 0, got {period_ms}")
    frames = [
        Image.fromarray(frame).quantize(256, method=Image.Quantize.MEDIANCUT)
        for frame in (image, reconstruction)
    ]
    buffer = io.BytesIO()
    frames[0].save(
        buffer, format="GIF", save_all=True, append_images=frames[1:], duration=period_ms, loop=0
    )
    return buffer.getvalue()


def _check_pair(image: np.ndarray, reconstruction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    image, reconstruction = _check_image(image), _check_image(reconstruction)
    if image.shape != reconstruction.shape:
        raise ValueError(f"shapes differ: {image.shape} vs {reconstruction.shape}")
    return image, reconstruction


# ---------------------------------------------------------------------------------------------
# The sheet


def sheet_shape(
    num_rows: int, num_columns: int, panel_shape: tuple[int, int], *, has_header: bool = True
) -> tuple[int, int]:
    """(height, width) of the sheet `sheet` draws for a grid of panels of (H, W) px.

    height = header + rows * (TITLE_PX + H) + (rows + 1) * GAP_PX, width = columns * W +
    (columns + 1) * GAP_PX, with header = HEADER_PX when the sheet has one.
    """
    panel_h, panel_w = panel_shape
    header = HEADER_PX if has_header else 0
    return (
        header + num_rows * (TITLE_PX + panel_h) + (num_rows + 1) * GAP_PX,
        num_columns * panel_w + (num_columns + 1) * GAP_PX,
    )


@functools.lru_cache(maxsize=4)
def _font(size_px: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size_px)  # Pillow's bundled font: no system fonts needed


def _fit(text: str, font, width_px: int) -> str:
    """`text`, cut with an ellipsis to fit `width_px`."""
    if font.getlength(text) <= width_px:
        return text
    while text and font.getlength(text + "...") > width_px:
        text = text[:-1]
    return text + "..."


def _draw_text(canvas, xy: tuple[int, int], text: str, size_px: int, fill, width_px: int) -> None:
    from PIL import ImageDraw

    font = _font(size_px)
    ImageDraw.Draw(canvas).text(xy, _fit(text, font, width_px), fill=fill, font=font)


def sheet(rows: Sequence[Sequence[Panel]], header: str | None = None) -> np.ndarray:
    """All panels on one white image, in their grid, each under a two-line title strip.

    Args:
        rows: the grid (`Comparison.rows`); rows of equal length; every panel image of one shape.
            A placeholder is drawn as a light grey cell with its subtitle in it.
        header: a line across the top (e.g. the image name, K_d and θ), or None.

    Returns:
        (height, width, 3) uint8 with (height, width) = `sheet_shape(...)`; the panel in row r,
        column c starts at y = header + GAP_PX + r * (TITLE_PX + H + GAP_PX) + TITLE_PX,
        x = GAP_PX + c * (W + GAP_PX).

    Raises:
        ValueError: an empty grid, ragged rows, no panel with an image, or images of mixed shapes.
    """
    from PIL import Image

    if not rows or not rows[0] or any(len(row) != len(rows[0]) for row in rows):
        raise ValueError("a sheet needs a non-empty grid with rows of equal length")
    shapes = {panel.image.shape for row in rows for panel in row if panel.image is not None}
    if len(shapes) != 1:
        raise ValueError(f"the panels must all have one (H, W, 3) shape, got {sorted(shapes)}")
    panel_h, panel_w, _ = shapes.pop()
    height, width = sheet_shape(
        len(rows), len(rows[0]), (panel_h, panel_w), has_header=bool(header)
    )
    canvas = Image.new("RGB", (width, height), _BACKGROUND)
    top = 0
    if header:
        _draw_text(canvas, (GAP_PX, 6), header, _HEADER_FONT_PX, _TEXT, width - 2 * GAP_PX)
        top = HEADER_PX
    for r, row in enumerate(rows):
        y = top + GAP_PX + r * (TITLE_PX + panel_h + GAP_PX)
        for c, panel in enumerate(row):
            x = GAP_PX + c * (panel_w + GAP_PX)
            _draw_text(canvas, (x + 2, y + 2), panel.title, _TITLE_FONT_PX, _TEXT, panel_w - 4)
            if panel.image is None:
                canvas.paste(_PLACEHOLDER, (x, y + TITLE_PX, x + panel_w, y + TITLE_PX + panel_h))
                middle = y + TITLE_PX + panel_h // 2 - _TITLE_FONT_PX // 2
                _draw_text(
                    canvas, (x + 6, middle), panel.subtitle, _TITLE_FONT_PX, _SUBTEXT, panel_w - 12
                )
            else:
                subtitle_y = y + 2 + _TITLE_FONT_PX + 4
                _draw_text(
                    canvas,
                    (x + 2, subtitle_y),
                    panel.subtitle,
                    _TITLE_FONT_PX,
                    _SUBTEXT,
                    panel_w - 4,
                )
                canvas.paste(Image.fromarray(panel.image), (x, y + TITLE_PX))
    return np.asarray(canvas, dtype=np.uint8).copy()


def sheet_png(rows: Sequence[Sequence[Panel]], header: str | None = None) -> bytes:
    """`sheet` encoded as PNG bytes (`core.io.images.encode_png`)."""
    from core.io.images import encode_png

    return encode_png(sheet(rows, header))
