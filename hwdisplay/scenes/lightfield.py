"""Light fields captured or rendered in advance: a dense array of views, loaded from image files.

These layouts are read:

* an HCI 4D light-field benchmark folder (``input_Cam000.png`` … plus ``parameters.cfg``), :func:`load_hci`;
* a grid of image files named by a pattern with ``{y}`` and ``{x}`` fields, :func:`load_grid`, also with
  wildcards and named numeric fields (:mod:`hwdisplay.scenes.patterns`), so a Stanford Light Field Archive
  folder (``out_YY_XX_<v>_<u>.png``) is read with the camera position of every view;
* one EXR with the views tiled row-major, :func:`load_exr_tiled`;
* a Looking Glass quilt (``NAME_qsCxRaA.png`` or ``.exr``, :mod:`hwdisplay.io.quilt`), :func:`load_quilt`.

:func:`open_lightfield` picks the layout from the path. PNG values are sRGB-decoded to linear radiance,
EXR values are taken as linear radiance and must be finite and non-negative; of a multi-layer EXR (a
renderer's passes) the option ``layer`` picks the layer.
"""

from __future__ import annotations

import ast
import configparser
import re
import string
import warnings
from collections.abc import Callable, Sequence
from functools import partial
from itertools import count
from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.images import check_finite_nonnegative, read_exr, read_exr_with_attributes, read_png
from hwdisplay.io.quilt import QuiltLayout, parse_quilt_name, read_quilt
from hwdisplay.memory import check_allocation
from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene, positive_int
from hwdisplay.scenes.patterns import STANFORD_NAME, STANFORD_PATTERN, is_match_pattern, match_grid

_HCI_VIEW = re.compile(r"input_Cam(\d+)\.png", re.IGNORECASE)
_GRID_OPTIONS = ("views_y", "views_x")
_QUILT_OPTIONS = ("columns", "rows", "aspect")
#: The options of a light field from files (of their layouts: :func:`open_lightfield`).
OPTIONS = (*_GRID_OPTIONS, *_QUILT_OPTIONS, "layer")
#: The most views of a light field given as a grid of files (a list of that many paths is built first).
MAX_VIEWS = 1 << 20
#: The longest file name (a path component) of the common file systems, in bytes.
NAME_MAX = 255
#: A peak radiance this many times the 99.9th percentile gets a warning: the scale to the display follows it.
HOT_PEAK = 8.0


class LightFieldScene(Scene):
    """A still light field held in memory as a dense array of views.

    Parameters
    ----------
    views
        Linear radiance, shape ``(views_y, views_x, height, width, channels)``.
    name
        The scene specification it was made from (a path or pattern).
    metadata
        What the files said beyond the views (see :attr:`Scene.metadata`).
    disparity
        ``(nearest, farthest)`` disparity of the content in pixels per view step where the files say it.
    """

    depth_range_source = "file"

    def __init__(self, views: np.ndarray, name: str, metadata: dict[str, object] | None = None,
                 disparity: tuple[float, float] | None = None) -> None:
        views = np.ascontiguousarray(views, dtype=np.float32)
        if views.ndim != 5:
            raise InputError(f"{name}: light field must be (views_y, views_x, H, W, C), got {views.shape}")
        views_y, views_x, height, width, channels = views.shape
        super().__init__(RayLattice(views_y, views_x, height, width, frames=1, channels=channels), name)
        self.views = views
        self.metadata = dict(metadata or {})
        self._disparity = disparity

    def depth_range(self) -> tuple[float, float] | None:
        """``(nearest, farthest)`` disparity as the files give it (an HCI folder's ``disp_max``, ``disp_min``),
        else ``None``."""
        return self._disparity

    def _radiance(self, index: np.ndarray) -> np.ndarray:
        _, view_y, view_x, y, x = self.lattice.coords(index)
        return self.views[view_y, view_x, y, x]

    def peak(self) -> float:
        """The largest radiance of the light field (what the display's brightest ray is scaled to); warns
        where it stands far above the rest (a few hot pixels that would leave the whole target dark)."""
        peak = float(self.views.max())
        sample = self.views.reshape(-1)[:: max(1, self.views.size // (1 << 20))]
        typical = float(np.quantile(sample, 0.999))
        if peak > HOT_PEAK * typical:
            warnings.warn(f"{self.name}: the peak radiance {peak:g} is {peak / max(typical, 1e-30):.0f}× the 99.9th "
                          f"percentile {typical:g}, and the target is scaled by the peak: clip or tone-map the "
                          "input, or most of it will look dark", stacklevel=2)
        return peak


def _read_view(path: Path, layer: str | None = None) -> np.ndarray:
    """One view: PNG sRGB-decoded, EXR (its ``layer``) checked to be finite and non-negative."""
    if path.suffix.lower() == ".exr":
        image = read_exr(path, layer)
        check_finite_nonnegative(image, path)
        return image
    return read_png(path)


def _stack_views(
    files: Sequence[Path], views_y: int, views_x: int, reader: Callable[[Path], np.ndarray]
) -> np.ndarray:
    """Read ``views_y × views_x`` files (row-major) into one array, all the size of the first."""
    first = reader(files[0])
    check_allocation(f"{files[0].parent}: a light field of {views_y} × {views_x} views of {_size(first)}",
                     views_y * views_x * first.size * 4)
    views = np.empty((views_y, views_x, *first.shape), dtype=np.float32)
    views[0, 0] = first
    for i, path in enumerate(files[1:], start=1):
        image = reader(path)
        if image.shape != first.shape:
            raise InputError(f"{path}: view is {_size(image)} but {files[0].name} is {_size(first)}")
        views[divmod(i, views_x)] = image
    return views


def _size(image: np.ndarray) -> str:
    height, width, channels = image.shape
    return f"{width}×{height} pixels × {channels} channels"


def _hci_grid(config_path: Path) -> tuple[int, int, tuple[float, float] | None]:
    """``(num_cams_y, num_cams_x, disparity)`` from an HCI ``parameters.cfg``, from whichever section has
    them; ``disparity`` is ``(disp_max, disp_min)`` of its ``[meta]`` section where both are given (the
    benchmark's range of the content, px per view step; ``None`` otherwise)."""
    if not config_path.is_file():
        raise InputError(f"{config_path}: file not found (an HCI light-field folder needs one)")
    parser = configparser.ConfigParser(strict=False, interpolation=None, inline_comment_prefixes=("#", ";"))
    raw = config_path.read_bytes()
    encoding = "utf-16" if raw.startswith((b"\xff\xfe", b"\xfe\xff")) else "utf-8-sig"  # BOMs of editors
    # lines stripped: an indented line is not a continuation of the previous value (HCI files have none)
    text = "\n".join(line.strip() for line in raw.decode(encoding, errors="replace").splitlines())
    try:  # a dummy first section makes keys above the first section header legal
        parser.read_string("[top]\n" + text, source=str(config_path))
    except configparser.ParsingError as error:  # line numbers of the file, not of the text with [top]
        line, text = error.errors[0]  # text: the line's repr
        raise InputError(f"{config_path}: cannot parse line {line - 1}: {ast.literal_eval(text).strip()!r}") \
            from error
    except configparser.Error as error:
        raise InputError(f"{config_path}: cannot parse: {' '.join(str(error).split())}") from error
    found = {}
    for key in ("num_cams_y", "num_cams_x"):
        section = next((s for s in parser.sections() if parser.has_option(s, key)), None)
        if section is None:
            raise InputError(f"{config_path}: no {key} entry")
        found[key] = positive_int(parser.get(section, key), f"{config_path}: {key}")
    disparity = None
    if parser.has_option("meta", "disp_min") and parser.has_option("meta", "disp_max"):
        values = {key: parser.get("meta", key) for key in ("disp_min", "disp_max")}
        try:
            low, high = (float(values[key]) for key in ("disp_min", "disp_max"))
        except ValueError:
            low = high = float("nan")
        if not (np.isfinite(low) and np.isfinite(high) and low <= high and max(abs(low), abs(high)) <= 1e6):
            raise InputError(f"{config_path}: [meta] disp_min = {values['disp_min']!r}, disp_max = "
                             f"{values['disp_max']!r}: expected finite numbers with disp_min <= disp_max")
        disparity = (high, low)
    return found["num_cams_y"], found["num_cams_x"], disparity


def load_hci(folder: str | Path) -> LightFieldScene:
    """Load a light field in the layout of the HCI 4D light-field benchmark.

    Parameters
    ----------
    folder
        A folder with ``input_Cam000.png`` … ``input_CamNNN.png`` (row-major, view x fastest) and a
        ``parameters.cfg`` giving ``num_cams_x`` and ``num_cams_y``.

    Returns
    -------
    LightFieldScene
        The views, sRGB-decoded to linear RGB.

    Raises
    ------
    InputError
        If the folder or ``parameters.cfg`` is missing, a view is missing or extra, or views differ in size.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    found: dict[int, Path] = {}
    for m in sorted(filter(None, (_HCI_VIEW.fullmatch(p.name) for p in folder.iterdir())), key=lambda m: m[0]):
        number = int(m.group(1))
        if number in found:
            raise InputError(f"{folder / m.group(0)}: view {number} also given by {found[number].name}")
        found[number] = folder / m.group(0)
    if not found:
        raise InputError(f"{folder}: no input_Cam*.png views in the folder")
    views_y, views_x, disparity = _hci_grid(folder / "parameters.cfg")
    n_views = views_y * views_x
    grid = f"parameters.cfg gives {views_y} × {views_x} = {n_views} views"
    extra = sorted(i for i in found if i >= n_views)
    if extra:
        raise InputError(f"{found[extra[0]]}: view index {extra[0]} beyond the grid ({grid})")
    if len(found) < n_views:  # all found views lie in the grid, so some are missing
        first = next(i for i in range(n_views) if i not in found)
        raise InputError(f"{folder / f'input_Cam{first:03d}.png'}: missing ({grid}, {n_views - len(found)} missing)")
    views = _stack_views([found[i] for i in range(n_views)], views_y, views_x, read_png)
    return LightFieldScene(views, str(folder), disparity=disparity)


def _check_field_widths(pattern: str) -> None:
    """Refuse a format field that pads to more characters than a file name may have (``{x:>1000000000}``
    would build strings of a gigabyte before any file is looked for)."""
    try:
        fields = list(string.Formatter().parse(pattern))
    except ValueError:  # malformed braces: str.format names them
        return
    for _, name, spec, _ in fields:
        wide = [d for d in re.findall(r"\d+", spec or "") if len(d.lstrip("0")) > 3 or int(d) > NAME_MAX]
        if name is not None and wide:
            raise InputError(f"{pattern}: field {{{name}:{spec}}} pads to {wide[0]} characters, more than a file "
                             f"name may have ({NAME_MAX})")


def _grid_path(pattern: str, y: int, x: int) -> Path:
    return Path(pattern.format(y=y, x=x))


def load_grid(pattern: str, views_y: int | None = None, views_x: int | None = None,
              layer: str | None = None) -> LightFieldScene:
    """Load a light field from a grid of image files named by a pattern.

    Parameters
    ----------
    pattern
        A path with ``{y}`` (view row) and ``{x}`` (view column) format fields, both counted from 0,
        e.g. ``"lf/view_{y:02d}_{x:02d}.png"``. A file name with wildcards or other named fields, e.g.
        ``"lf/out_{y}_{x}_{v}_{u}.png"`` or ``"lf/out_{y}_{x}_*.png"``, is matched against the files of its
        folder instead (:func:`~hwdisplay.scenes.patterns.match_grid`: rows and columns are the numbers
        found, and each named field is recorded per view in the scene's metadata as ``view_fields``).
        ``.exr`` files are read as linear radiance (which must be finite and non-negative), other files as
        sRGB PNG.
    views_y, views_x
        Grid size; where not given, the files ``y = 0, 1, …`` (at ``x = 0``) and ``x = 0, 1, …`` (at
        ``y = 0``) that exist are counted (a matched pattern: all rows and columns found).
    layer
        The layer of multi-layer EXR views.

    Returns
    -------
    LightFieldScene
        One view per file of the grid, in linear radiance.

    Raises
    ------
    InputError
        If the pattern is malformed, a file of the grid is missing or bad, or views differ in size.
    """
    reader = partial(_read_view, layer=layer)
    if is_match_pattern(pattern):
        grid = match_grid(pattern, views_y, views_x)
        if grid.views_y * grid.views_x > MAX_VIEWS:
            raise InputError(f"{pattern}: a grid of {grid.views_y} × {grid.views_x} views is more than {MAX_VIEWS}")
        return LightFieldScene(_stack_views(grid.files, grid.views_y, grid.views_x, reader), pattern, grid.metadata())
    _check_field_widths(pattern)
    try:
        names = {_grid_path(pattern, y, x) for y, x in ((0, 0), (1, 0), (0, 1))}
    except (KeyError, IndexError, ValueError, TypeError, AttributeError) as error:
        raise InputError(f"{pattern}: bad image pattern ({error!r}); use {{y}} and {{x}} fields") from error
    if len(names) != 3:
        raise InputError(f"{pattern}: image pattern must use both a {{y}} and an {{x}} field")
    first = _grid_path(pattern, 0, 0)
    if not first.is_file():
        raise InputError(f"{first}: missing view file (pattern {pattern})")
    if views_y is None:
        views_y = next(y for y in count(1) if not _grid_path(pattern, y, 0).is_file())
    if views_x is None:
        views_x = next(x for x in count(1) if not _grid_path(pattern, 0, x).is_file())
    views_y = positive_int(views_y, f"{pattern}: views_y")
    views_x = positive_int(views_x, f"{pattern}: views_x")
    if views_y * views_x > MAX_VIEWS:
        raise InputError(f"{pattern}: a grid of {views_y} × {views_x} views is more than {MAX_VIEWS}")
    files = [_grid_path(pattern, y, x) for y in range(views_y) for x in range(views_x)]
    absent = next((path for path in files if not path.is_file()), None)
    if absent is not None:
        raise InputError(f"{absent}: missing view file (pattern {pattern}, {views_y} × {views_x} views)")
    return LightFieldScene(_stack_views(files, views_y, views_x, reader), pattern)


def load_exr_tiled(
    path: str | Path, views_y: int | None = None, views_x: int | None = None, layer: str | None = None
) -> LightFieldScene:
    """Load a light field from one EXR image with the views tiled row-major.

    View ``(vy, vx)`` occupies rows ``vy·H … (vy+1)·H`` and columns ``vx·W … (vx+1)·W``.

    Parameters
    ----------
    path
        The EXR file.
    views_y, views_x
        Grid size; where not given, read from the string header attributes ``views_y`` / ``views_x``
        (as :func:`~hwdisplay.io.images.write_exr` writes them).
    layer
        The layer of a multi-layer EXR (see :func:`~hwdisplay.io.images.read_exr_with_attributes`).

    Returns
    -------
    LightFieldScene
        The image's tiles as views, row-major, in linear radiance.

    Raises
    ------
    InputError
        If the file is bad, holds NaN/Inf or negative values, the grid size is unknown, or the image size
        is not divisible by it.
    """
    path = Path(path)
    image, attributes = read_exr_with_attributes(path, layer)
    check_finite_nonnegative(image, path)
    grid = {}
    for key, given in (("views_y", views_y), ("views_x", views_x)):
        if given is None:
            if key not in attributes:
                raise InputError(f"{path}: {key} not given and no {key!r} header attribute")
            given = attributes[key]
        grid[key] = positive_int(given, f"{path}: {key}")
    views_y, views_x = grid["views_y"], grid["views_x"]
    rows, cols, channels = image.shape
    if rows % views_y or cols % views_x:
        raise InputError(
            f"{path}: image of {cols}×{rows} pixels does not split into {views_y} × {views_x} views"
        )
    height, width = rows // views_y, cols // views_x
    views = image.reshape(views_y, height, views_x, width, channels).transpose(0, 2, 1, 3, 4)
    return LightFieldScene(views, str(path))


def load_quilt(path: str | Path, layout: QuiltLayout | None = None, layer: str | None = None) -> LightFieldScene:
    """Load a Looking Glass quilt as a light field of one row of views (:mod:`hwdisplay.io.quilt`).

    Parameters
    ----------
    path
        A ``.png`` or ``.exr`` quilt.
    layout
        Columns, rows and aspect; where not given, from the file name (``NAME_qsCxRaA``).
    layer
        The layer of a multi-layer EXR quilt.

    Returns
    -------
    LightFieldScene
        ``1 × columns·rows`` views, view 0 (the quilt's bottom-left tile) the leftmost; the layout recorded
        in the metadata as ``quilt``.

    Raises
    ------
    InputError
        If the file is bad, the layout unknown, or the image does not split into it.
    """
    views, layout = read_quilt(path, layout, layer)
    quilt = {"columns": layout.columns, "rows": layout.rows, "aspect": layout.aspect}
    return LightFieldScene(views[None], str(path), {"quilt": quilt})


def _positive_float(value: str, what: str) -> float:
    """``value`` as a finite positive float, else ``InputError`` naming ``what``."""
    try:
        number = float(value)
    except ValueError:
        number = 0.0
    if not (np.isfinite(number) and number > 0):
        raise InputError(f"{what} must be a positive number, got {value!r}")
    return number


def _quilt_layout(path: str, options: dict[str, str]) -> QuiltLayout | None:
    """The layout of a quilt: the name's, with ``columns``, ``rows``, ``aspect`` options taking precedence;
    ``None`` where ``path`` is no quilt (no tag, no options)."""
    named = parse_quilt_name(path)
    given = {key: options[key] for key in _QUILT_OPTIONS if key in options}
    if named is None and not given:
        return None
    if named is None and not {"columns", "rows"} <= given.keys():
        raise InputError(f"{path}: a quilt not named NAME_qsCxRaA needs both options columns and rows")
    columns, rows = (positive_int(given[key], f"{path}: option {key}") if key in given else getattr(named, key)
                     for key in ("columns", "rows"))
    aspect = _positive_float(given["aspect"], f"{path}: option aspect") if "aspect" in given else \
        (named.aspect if named is not None else None)
    return QuiltLayout(columns, rows, aspect)


def _refuse(path: str, options: dict[str, str], keys: Sequence[str], why: str) -> None:
    """Raise ``InputError`` if any of ``keys`` is among ``options``: they do not apply to this layout."""
    given = sorted(set(keys) & options.keys())
    if given:
        raise InputError(f"{path}: options {', '.join(given)} do not apply to {why}")


def refuse_unknown(path: str, options: dict[str, str], accepted: Sequence[str] = OPTIONS) -> None:
    """Raise ``InputError`` for any of ``options`` not among ``accepted``, listing those accepted."""
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise InputError(
            f"{path}: unknown light-field option(s) {', '.join(unknown)}; accepted: {', '.join(sorted(accepted))}"
        )


def open_lightfield(path: str, options: dict[str, str]) -> LightFieldScene:
    """Open a light field, choosing the loader from the path.

    Parameters
    ----------
    path
        A folder with ``parameters.cfg`` or ``input_Cam*.png`` (HCI layout, :func:`load_hci`); a folder of
        Stanford Light Field Archive views ``out_YY_XX_<v>_<u>.png`` (:func:`load_grid` with
        ``out_{y}_{x}_{v}_{u}.png``); a pattern containing ``{`` that is not itself an existing path
        (:func:`load_grid`); a ``.png`` or ``.exr`` quilt named ``NAME_qsCxRaA`` or given ``columns`` and
        ``rows`` (:func:`load_quilt`); or an ``.exr`` file of tiled views (:func:`load_exr_tiled`).
    options
        ``views_y`` and ``views_x``, positive integers as strings, for the grid, Stanford and tiled EXR
        layouts; ``columns``, ``rows`` (positive integers) and ``aspect`` (a positive number) for quilts;
        ``layer`` for EXR files (the layer of a multi-layer EXR).

    Returns
    -------
    LightFieldScene
        The light field.

    Raises
    ------
    InputError
        For an unknown option, a bad option value, an option of another layout, a path of none of the
        layouts, or a bad file.
    """
    refuse_unknown(path, options)
    grid = {key: positive_int(options[key], f"{path}: option {key}") for key in _GRID_OPTIONS if key in options}
    layer = options.get("layer")
    folder = Path(path)
    is_exr = folder.suffix.lower() == ".exr"
    if "{" in path and not folder.exists():  # an existing folder or file may have braces in its path
        _refuse(path, options, _QUILT_OPTIONS, "an image pattern")
        if layer is not None and not is_exr:
            raise InputError(f"{path}: option layer applies to EXR files only")
        return load_grid(path, **grid, layer=layer)
    if folder.is_dir() and ((folder / "parameters.cfg").exists()
                            or any(_HCI_VIEW.fullmatch(p.name) for p in folder.iterdir())):
        _refuse(path, options, OPTIONS, "an HCI folder (its parameters.cfg gives the grid)")
        return load_hci(folder)
    if folder.is_dir() and any(STANFORD_NAME.fullmatch(p.name) for p in folder.iterdir()):
        _refuse(path, options, (*_QUILT_OPTIONS, "layer"), "a Stanford archive folder (PNG views)")
        return load_grid(str(folder / STANFORD_PATTERN), **grid)
    if folder.suffix.lower() in (".png", ".exr"):
        layout = _quilt_layout(path, options)
        if layout is not None:
            _refuse(path, options, _GRID_OPTIONS, "a quilt (its views are one row: give columns and rows)")
            return load_quilt(folder, layout, layer)
    if is_exr:
        return load_exr_tiled(folder, **grid, layer=layer)
    if not folder.exists():
        raise InputError(f"{path}: no such file or folder")
    if folder.is_dir() and not any(folder.iterdir()):
        raise InputError(f"{path}: empty folder (an HCI light field needs input_Cam*.png and parameters.cfg)")
    raise InputError(f"{path}: not a light-field folder, image pattern, quilt or EXR file")


def open_image(path: str) -> LightFieldScene:
    """Open one image as a light field of a single view (for 2D displays such as pixel sharing): an 8- or
    16-bit PNG (sRGB-decoded) or an EXR (linear; ``?views_y=&views_x=`` not needed; ``?layer=NAME`` picks
    the layer of a multi-layer EXR)."""
    file, _, query = path.partition("?")
    file, options = Path(file), dict(parse_qsl(query, keep_blank_values=True))
    if query and (set(options) != {"layer"} or file.suffix.lower() != ".exr"):
        raise InputError(f"scene {path}: an image takes no options but ?layer=NAME (the layer of an EXR)",
                         field="scene")
    layer = options.get("layer")
    if file.suffix.lower() == ".png":
        return LightFieldScene(_read_view(file)[None, None], path)
    if file.suffix.lower() == ".exr":
        scene = load_exr_tiled(file, 1, 1, layer=layer)
        scene.name = path
        return scene
    raise InputError(f"scene {path}: not a PNG or EXR image", field="scene")
