"""The groups of objects and their file format: ObjectGroups, load_groups.

An object is one label k >= 1 of one level l of the label images; its key, where a single number
is wanted, is ``l << LABEL_BITS | k``. ObjectGroups holds, per object, its group of Gaussians G_o
(ExtrinSplat (CVPR 2026), Sec. 3.3: F_o minus its neutral points C_o) and where its masks were
seen; ``ObjectGroups.save`` and ``load_groups`` write and read it as one .npz file without pickles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from extrinsplat._checks import is_whole
from extrinsplat.io.files import read_npz, write_atomically

LABEL_BITS = 32  # an object's key: level << LABEL_BITS | label
GROUPS_FORMAT, GROUPS_VERSION = "extrinsplat.groups", 1


class GroupsFormatError(ValueError):
    """A groups file that is not one, is damaged, or comes from a newer version."""


@dataclass(frozen=True, eq=False)
class ObjectGroups:
    """The Gaussians of every object, one row per object.

    The groups G_o = F_o minus C_o of ExtrinSplat (CVPR 2026), Sec. 3.3, for every object o of
    every level, as `group_objects` makes them. Objects are addressed by row (negative rows
    count from the end) or by id ("L0_12"). The members are kept canonical (CSR, each row's ids
    sorted and once, no stored zeros), so that ``gaussians(o)`` is always sorted, whatever
    sparse matrix was given. Groups compare by identity.

    Parameters
    ----------
    members : scipy.sparse.csr_matrix, (O, N), bool
        Row o holds the Gaussian ids of G_o (any sparse matrix; stored as canonical CSR).
    levels : numpy.ndarray, (O,), int32
        Granularity level of each object (kept as a read-only view).
    labels : numpy.ndarray, (O,), int32
        Its label k >= 1 at that level: the id in the label images (kept read-only).
    view_areas : scipy.sparse.csr_matrix, (O, V), int64
        Mask area in pixels of object o in view v, stored where > 0; V is the number of cameras
        given, and views left out by ``views=`` have none.
    view_names : tuple of str, (V,)
        Camera names, in the order of the cameras given.
    n_gaussians : int
        N, the number of Gaussians of the scene.
    diagnostics : dict, optional
        Per object, (O,) int64 arrays: "foreground" |F_o|, "neutral_removed" |F_o & C_o|,
        "candidates" the Gaussians with W1_o > 0. Per member, (nnz,) float32 arrays aligned with
        ``members.indices``: "member_margin" (W1 - W0) / (W1 + W0) in (0, 1] and
        "member_entropy" H_o(g) in bits (Eq. (4)). "seen": (N,) bool, visible in at least one
        view used. And the settings used ("tau_h", "tau_alpha", "neutral", "views_used").

    Raises
    ------
    ValueError
        When the shapes of members, levels, labels and view_areas do not agree.
    """

    members: sp.csr_matrix
    levels: np.ndarray
    labels: np.ndarray
    view_areas: sp.csr_matrix
    view_names: tuple
    n_gaussians: int
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self):
        members = sp.csr_matrix(self.members, dtype=bool)
        if not members.has_canonical_format:
            members = members.copy()
            members.sum_duplicates()  # sorts each row and merges repeated ids
        if members.nnz and not members.data.all():
            members = members.copy()
            members.eliminate_zeros()
        object.__setattr__(self, "members", members)
        for name in ("levels", "labels"):  # read-only views: object_ids and the id table are cached
            view = np.asarray(getattr(self, name)).view()
            view.flags.writeable = False
            object.__setattr__(self, name, view)
        n_objects = members.shape[0]
        if np.shape(self.levels) != (n_objects,) or np.shape(self.labels) != (n_objects,):
            raise ValueError(
                f"groups: {n_objects} member rows but levels {np.shape(self.levels)} and labels {np.shape(self.labels)}"
            )
        if members.shape[1] != self.n_gaussians:
            raise ValueError(f"groups: members have {members.shape[1]} columns for {self.n_gaussians} Gaussians")
        if self.view_areas.shape != (n_objects, len(self.view_names)):
            raise ValueError(
                f"groups: view_areas {self.view_areas.shape}, expected ({n_objects}, {len(self.view_names)} views)"
            )

    def __len__(self) -> int:
        return int(self.levels.shape[0])

    @cached_property
    def object_ids(self) -> tuple[str, ...]:
        """Readable ids "L{level}_{label}", e.g. "L0_12", in row order."""
        return tuple(f"L{lv}_{k}" for lv, k in zip(self.levels.tolist(), self.labels.tolist()))

    @cached_property
    def _rows(self) -> dict[str, int]:
        return {oid: o for o, oid in enumerate(self.object_ids)}

    def index_of(self, object_id: str) -> int:
        """Row of an object id.

        Parameters
        ----------
        object_id : str
            An id such as "L0_12" (level 0, label 12).

        Returns
        -------
        int
            Its row, in 0 .. O - 1.

        Raises
        ------
        KeyError
            Naming the id, when these groups have no such object.
        """
        try:
            return self._rows[object_id]
        except (KeyError, TypeError):
            raise KeyError(f"no object {object_id!r} in these groups") from None

    def row(self, o: int | str) -> int:
        """The row of an object given by row or by id.

        Parameters
        ----------
        o : int or str
            A row (negative rows count from the end) or an id such as "L0_12".

        Returns
        -------
        int
            The row, in 0 .. O - 1.

        Raises
        ------
        IndexError
            For a row out of range.
        KeyError
            For an id these groups do not have.
        TypeError
            For anything but a whole number or a string.
        """
        if isinstance(o, str):
            return self.index_of(o)
        if not is_whole(o):
            raise TypeError(f"an object is a row number or an id such as 'L0_1', got {o!r}")
        if not -len(self) <= o < len(self):
            raise IndexError(f"object row {o} out of range for {len(self)} objects")
        return int(o) % len(self)

    def gaussians(self, o: int | str) -> np.ndarray:
        """The Gaussians of one object.

        Parameters
        ----------
        o : int or str
            The object: a row or an id (see `row`).

        Returns
        -------
        numpy.ndarray, (|G_o|,), int64
            Its Gaussian ids, sorted.
        """
        o, m = self.row(o), self.members
        return m.indices[m.indptr[o] : m.indptr[o + 1]].astype(np.int64)

    def sizes(self) -> np.ndarray:
        """The size of every group.

        Returns
        -------
        numpy.ndarray, (O,), integer (the dtype of ``members.indptr``)
            The number of Gaussians |G_o| of each object, in row order.
        """
        return np.diff(self.members.indptr)

    def views(self, o: int | str) -> tuple[np.ndarray, np.ndarray]:
        """The views in which an object's mask is present.

        Parameters
        ----------
        o : int or str
            The object: a row or an id (see `row`).

        Returns
        -------
        views : numpy.ndarray, (k,), int64
            Indices of the views (into the cameras given), largest mask area first; ties in
            increasing view order.
        areas : numpy.ndarray, (k,), int64
            The mask areas in pixels, in the same order.
        """
        o, a = self.row(o), self.view_areas
        cols, areas = a.indices[a.indptr[o] : a.indptr[o + 1]], a.data[a.indptr[o] : a.indptr[o + 1]]
        order = np.lexsort((cols, -areas))  # ties: lower view index first
        return cols[order].astype(np.int64), areas[order].astype(np.int64)

    def key_views(self, o: int | str, n: int = 3) -> np.ndarray:
        """The key views of an object: those with its largest mask areas.

        Parameters
        ----------
        o : int or str
            The object: a row or an id (see `row`).
        n : int, default 3
            How many views, a whole number >= 1.

        Returns
        -------
        numpy.ndarray, (min(n, k),), int64
            View indices, largest mask area first (see `views`).

        Raises
        ------
        ValueError
            When n is not a whole number >= 1.
        """
        if not is_whole(n, 1):
            raise ValueError(f"n must be a whole number >= 1, got {n!r}")
        return self.views(o)[0][:n]

    def objects_at(self, level: int) -> np.ndarray:
        """The objects of one level.

        Parameters
        ----------
        level : int
            A granularity level.

        Returns
        -------
        numpy.ndarray, int64
            Their rows, ascending.
        """
        return np.flatnonzero(self.levels == level)

    def save(self, path, overwrite: bool = False) -> Path:
        """Write the groups to one .npz file (no pickles), atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The file to write (read it back with `load_groups`).
        overwrite : bool, default False
            Replace an existing file.

        Returns
        -------
        pathlib.Path
            The path written.

        Raises
        ------
        ValueError
            When a diagnostic is neither numbers nor strings (it would need a pickle).
        FileExistsError
            When the file exists and overwrite is False.
        """
        arrays = dict(
            format=np.array(GROUPS_FORMAT),
            version=np.array(GROUPS_VERSION),
            n_gaussians=np.array(self.n_gaussians),
            members_indptr=self.members.indptr,
            members_indices=self.members.indices,
            levels=self.levels,
            labels=self.labels,
            view_names=np.array(self.view_names, dtype=str),
            areas_indptr=self.view_areas.indptr,
            areas_indices=self.view_areas.indices,
            areas_data=self.view_areas.data,
        )
        for key, value in self.diagnostics.items():
            array = np.asarray(value)
            if array.dtype.hasobject:  # would be pickled, and load_groups refuses pickles
                raise ValueError(
                    f"diagnostic {key!r} is not numbers or strings ({type(value).__name__}): it cannot be saved"
                )
            arrays[f"diag_{key}"] = array
        return write_atomically(path, lambda f: np.savez(f, **arrays), overwrite=overwrite)


_GROUPS_KEYS = (
    "format",
    "version",
    "n_gaussians",
    "members_indptr",
    "members_indices",
    "levels",
    "labels",
    "view_names",
    "areas_indptr",
    "areas_indices",
    "areas_data",
)
# diagnostics with one value per object, per member, per Gaussian
_PER_OBJECT = ("foreground", "neutral_removed", "candidates")
_PER_MEMBER, _PER_GAUSSIAN = ("member_margin", "member_entropy"), ("seen",)


def load_groups(path) -> ObjectGroups:
    """Read groups written by `ObjectGroups.save`.

    Parameters
    ----------
    path : str or os.PathLike
        A groups file (.npz).

    Returns
    -------
    ObjectGroups
        The groups, checked: shapes, dtypes, sorted distinct members, whole positive areas.

    Raises
    ------
    FileNotFoundError
        When there is no such file.
    GroupsFormatError
        Naming the file and the problem, when it is not a groups file, is damaged, or comes from
        a newer version of extrinsplat.
    """
    path = Path(path)
    try:
        data = read_npz(path, members=_is_groups_member)  # other members are skipped unread
    except FileNotFoundError:
        raise
    except (ValueError, OSError) as e:  # not a zip, damaged members, unreadable
        raise GroupsFormatError(f"{path}: not a readable groups file ({e})") from None
    if data.get("format", np.zeros(0)).shape != () or str(data["format"]) != GROUPS_FORMAT:
        raise GroupsFormatError(f"{path}: not an extrinsplat groups file")
    try:
        return _groups_from_arrays(data)
    except GroupsFormatError as e:
        raise GroupsFormatError(f"{path}: {e}") from None
    except (KeyError, ValueError, TypeError, IndexError) as e:
        raise GroupsFormatError(f"{path}: damaged groups file ({type(e).__name__}: {e})") from None


_GROUPS_MEMBERS = frozenset(
    (
        "format",
        "version",
        "n_gaussians",
        "members_indptr",
        "members_indices",
        "levels",
        "labels",
        "view_names",
        "areas_indptr",
        "areas_indices",
        "areas_data",
    )
)


def _is_groups_member(name: str) -> bool:
    """Whether load_groups reads an .npz member: the arrays save writes, diagnostics (diag_*) included."""
    return name in _GROUPS_MEMBERS or name.startswith("diag_")


def _groups_from_arrays(data: dict[str, np.ndarray]) -> ObjectGroups:
    version = data.get("version")
    if version is None or version.shape != () or version.dtype.kind not in "iu":
        raise GroupsFormatError("damaged groups file: no version number")
    if int(version) < 1:
        raise GroupsFormatError(f"damaged groups file: version {int(version)}")
    if int(version) > GROUPS_VERSION:  # before anything else: a newer file may hold other arrays
        raise GroupsFormatError(
            f"groups format version {int(version)} is newer than this extrinsplat reads ({GROUPS_VERSION});"
            " upgrade extrinsplat"
        )
    missing = [k for k in _GROUPS_KEYS if k not in data]
    if missing:
        raise GroupsFormatError(f"damaged groups file: no {', '.join(missing)}")
    for key in _GROUPS_KEYS[2:]:
        kind = "U" if key == "view_names" else "iuf" if key == "areas_data" else "iu"
        if data[key].dtype.kind not in kind:
            raise GroupsFormatError(f"damaged groups file: {key} stored as {data[key].dtype}")
    if data["n_gaussians"].shape != ():
        raise GroupsFormatError("damaged groups file: n_gaussians is not a single number")
    n, levels, labels = int(data["n_gaussians"]), data["levels"], data["labels"]
    if levels.ndim != 1 or labels.shape != levels.shape or data["view_names"].ndim != 1:
        raise GroupsFormatError(
            f"damaged groups file: {levels.shape} levels, {labels.shape} labels, {data['view_names'].shape} view names"
        )
    if levels.size and (
        levels.min() < 0 or levels.max() > 255 or labels.min() < 1 or labels.max() > np.iinfo(np.int32).max
    ):
        raise GroupsFormatError("damaged groups file: levels must be 0..255 and labels 1..2^31-1")
    levels, labels = levels.astype(np.int32), labels.astype(np.int32)
    if np.unique((levels.astype(np.int64) << LABEL_BITS) | labels).size != levels.size:
        raise GroupsFormatError("damaged groups file: an object (level, label) appears twice")
    areas_data = data["areas_data"]
    if areas_data.size and not (
        np.isfinite(areas_data).all() and areas_data.min() > 0 and (areas_data == np.round(areas_data)).all()
    ):
        raise GroupsFormatError("damaged groups file: mask areas must be whole numbers of pixels > 0")
    for key in ("members_indptr", "areas_indptr"):
        indptr = data[key]
        if indptr.size == 0 or indptr[0] != 0 or (np.diff(indptr) < 0).any():
            raise GroupsFormatError(f"damaged groups file: {key} does not start at 0 and rise")
    names = tuple(str(x) for x in data["view_names"])
    members = sp.csr_matrix(
        (np.ones(data["members_indices"].size, bool), data["members_indices"], data["members_indptr"]),
        shape=(levels.size, n),
    )
    areas = sp.csr_matrix(
        (data["areas_data"], data["areas_indices"], data["areas_indptr"]), shape=(levels.size, len(names))
    )
    members.check_format(full_check=True)
    areas.check_format(full_check=True)
    if not (members.has_sorted_indices and members.has_canonical_format):
        raise GroupsFormatError("damaged groups file: a group's Gaussian ids are not sorted and distinct")
    diagnostics = {k[5:]: (v.item() if v.ndim == 0 else v) for k, v in data.items() if k.startswith("diag_")}
    sizes = (
        dict.fromkeys(_PER_OBJECT, levels.size)
        | dict.fromkeys(_PER_MEMBER, members.nnz)
        | dict.fromkeys(_PER_GAUSSIAN, n)
    )
    for key, value in diagnostics.items():
        if key in sizes:
            expected = sizes[key]
            if np.shape(value) != (expected,):
                raise GroupsFormatError(
                    f"damaged groups file: diagnostic {key!r} has shape {value.shape}, expected ({expected},)"
                )
    return ObjectGroups(members, levels, labels, areas, names, n, diagnostics)
