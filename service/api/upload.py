"""``POST /v1/skills`` as ``multipart/form-data``: a user's recording files and the import options as form fields.

The files are what :func:`core.demos.load_demonstrations` reads — ROS 1 ``.bag``, robomimic ``.hdf5`` / ``.h5``,
``.json``, ``.npz`` — or a ``.zip`` / ``.tar`` / ``.tar.gz`` / ``.tgz`` archive of a folder: a ROS 2 bag (its
``metadata.yaml`` with the ``.mcap`` or ``.db3`` storage; the storage file alone is refused with that hint, the
reader needs the metadata), a LeRobot dataset with ``meta/info.json``, a folder of CSV files.  Each is written
under its own name (made safe) into a temporary folder, read, and the folder removed; an archive is unpacked there
first (no absolute paths, no ``..``, no links, at most :data:`MAX_ARCHIVE_MEMBERS` members
and :data:`MAX_UNPACKED_FACTOR` × the body limit unpacked, counted while writing).

Every file is read before anything is stored, and the demonstrations then go through the same validation as a JSON
body (:class:`service.schemas.SkillCreate`): a file that cannot be read, a missing or wrong topic or key, or an
option that does not apply is a 422 naming the file (``body.files.i``) with the reader's message (which names the
topic, key or episode); nothing is stored.  The request body limit (``CADENCE_MAX_BODY_BYTES``, 413) holds for the
whole multipart body as for JSON.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
import tarfile
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO, Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from core.errors import CadenceError
from service.api.errors import FieldProblem

__all__ = [
    "SkillUpload",
    "UploadedFile",
    "UploadProblem",
    "UPLOAD_OPTION_FIELDS",
    "parse_form",
    "read_uploaded",
    "upload_digest",
    "demonstrations_payload",
    "validation_errors",
    "MAX_FILES",
    "MAX_UNPACKED_FACTOR",
]

log = logging.getLogger(__name__)

MAX_FILES = 50
MAX_ARCHIVE_MEMBERS = 10_000
MAX_UNPACKED_FACTOR = 16
_RECORDING_SUFFIXES = (".bag", ".mcap", ".db3", ".hdf5", ".h5", ".json", ".npz")
_ARCHIVE_SUFFIXES = (".zip", ".tar", ".tar.gz", ".tgz")
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")

#: The form fields that are reader options of core.load_demonstrations (the rest: name, dt, config, files).
UPLOAD_OPTION_FIELDS = ("topic", "frame", "cuts", "position", "orientation", "channel", "episode")

Text = Annotated[str, Field(min_length=1, max_length=200)]


class UploadProblem(FieldProblem):
    """A form field or an uploaded file that cannot be used (answered with 422 naming it)."""


class SkillUpload(BaseModel):
    """The form fields of a multipart ``POST /v1/skills`` (``files`` are the recording files, one part each)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    name: Annotated[str, Field(min_length=1, max_length=100)]
    files: list[bytes] = Field(
        default_factory=list,
        description="recording files, one part each: .bag, .hdf5/.h5, .json, .npz, or a .zip/.tar/.tar.gz/.tgz "
        "of a ROS 2 bag folder (metadata.yaml + .mcap/.db3), a LeRobot dataset or a CSV folder",
        json_schema_extra={"items": {"type": "string", "format": "binary"}},
    )
    dt: Annotated[float, Field(gt=0, le=10.0, allow_inf_nan=False)] | None = Field(
        default=None, description="sample period for files without timing (robomimic: overrides control_freq)"
    )
    config: Annotated[str, Field(max_length=2000)] | None = Field(
        default=None, description='the training options as JSON, e.g. {"n_phases": 3, "primitive": "gmr"}'
    )
    topic: Text | None = Field(default=None, description="bag: the pose topic (default: the only pose-type topic)")
    frame: Text | None = Field(default=None, description="bag: child frame of TF / TransformStamped topics")
    cuts: Annotated[list[Annotated[float, Field(ge=0, allow_inf_nan=False)]], Field(max_length=100)] = Field(
        default_factory=list, description="bag: cut into demonstrations at these seconds after the first stamp"
    )
    position: Text | None = Field(default=None, description="HDF5 / LeRobot: position key, e.g. obs/robot0_eef_pos")
    orientation: Text | None = Field(
        default=None,
        description='HDF5 / LeRobot: quaternion key (x y z w), e.g. observation.state[3:7]; bags: "pose"; "none" '
        "reads positions only",
    )
    channel: Annotated[list[Text], Field(max_length=16)] = Field(
        default_factory=list, description="an extra channel NAME=SOURCE (topic or key); repeat the field"
    )
    episode: Annotated[list[Text], Field(max_length=1000)] = Field(
        default_factory=list, description="HDF5 / LeRobot: read only these episodes; repeat the field"
    )

    @field_validator("channel")
    @classmethod
    def _channels(cls, items: list[str]) -> list[str]:
        for item in items:
            name, sep, source = item.partition("=")
            if not sep or not name.strip() or not source.strip():
                raise ValueError(f"a channel is NAME=SOURCE (e.g. wrench=/ft_sensor), got {item!r}")
        return items

    def reader_options(self) -> dict[str, Any]:
        """Keyword options of :func:`core.demos.load_demonstrations` (only those given)."""
        opts: dict[str, Any] = {}
        for key in ("topic", "frame", "position"):
            if getattr(self, key) is not None:
                opts[key] = getattr(self, key)
        if self.cuts:
            opts["cuts"] = list(self.cuts)
        if self.orientation is not None:
            opts["orientation"] = None if self.orientation.strip().lower() == "none" else self.orientation
        if self.channel:
            opts["channels"] = {n.strip(): s.strip() for n, _, s in (c.partition("=") for c in self.channel)}
        if self.episode:
            opts["episodes"] = [int(e) if e.isdigit() else e for e in self.episode]
        return opts

    def config_dict(self) -> dict[str, Any]:
        if self.config is None or not self.config.strip():
            return {}
        try:
            value = json.loads(self.config)
        except json.JSONDecodeError as exc:
            message = f'is not JSON ({exc.msg}); send an object like {{"n_phases": 3}}'
            raise UploadProblem("body.config", message) from None
        if not isinstance(value, dict):
            raise UploadProblem("body.config", 'must be a JSON object like {"n_phases": 3}')
        return value


@dataclass(frozen=True)
class UploadedFile:
    """One file part: the name the client gave and the spooled file object."""

    filename: str
    file: IO[bytes]


def parse_form(form: Any) -> tuple[SkillUpload, list[UploadedFile]]:
    """The form fields (validated; unknown fields are 422) and the file parts of a multipart form.

    Raises
    ------
    UploadProblem
        A text value where a file belongs, a file where text belongs, no file, too many files.
    ValidationError
        A form field that does not validate (the caller answers 422 per field).
    """
    files: list[UploadedFile] = []
    fields: dict[str, Any] = {}
    repeated = {"cuts", "channel", "episode"}
    for key, value in form.multi_items():
        if hasattr(value, "filename") and hasattr(value, "file"):
            if key != "files":
                raise UploadProblem(f"body.{key}", "is a file; recording files go in the field 'files'")
            files.append(UploadedFile(str(value.filename or f"file{len(files)}"), value.file))
        elif key == "files":
            raise UploadProblem(f"body.files.{len(files)}", "is text, not a file; attach the recording file itself")
        elif key in repeated:
            fields.setdefault(key, []).extend(v for v in str(value).split(",") if v.strip() or key != "cuts")
        elif key in fields:
            raise UploadProblem(f"body.{key}", "is given twice; give it once")
        else:
            fields[key] = value
    upload = SkillUpload.model_validate(fields)
    if not files:
        raise UploadProblem("body.files", "no recording file attached; send one part named 'files' per file")
    if len(files) > MAX_FILES:
        raise UploadProblem("body.files", f"{len(files)} files; at most {MAX_FILES} per skill")
    return upload, files


def safe_name(filename: str, index: int) -> str:
    """A file name without folders or unusual characters, keeping the suffixes the readers look at."""
    base = PurePosixPath(filename.replace("\\", "/")).name
    cleaned = _SAFE.sub("_", base).strip("._") or f"file{index}"
    return cleaned[:120]


def _suffix(name: str) -> str:
    lowered = name.lower()
    for suffix in _ARCHIVE_SUFFIXES + _RECORDING_SUFFIXES:
        if lowered.endswith(suffix):
            return suffix
    return ""


def _copy_limited(src: IO[bytes], dst: IO[bytes], budget: list[int], what: str) -> None:
    while True:
        chunk = src.read(1 << 20)
        if not chunk:
            return
        budget[0] -= len(chunk)
        if budget[0] < 0:
            raise UploadProblem(what, "unpacks to more than the upload allows; send the recording files directly")
        dst.write(chunk)


def _member_path(root: Path, name: str, what: str) -> Path:
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if not parts or name.startswith(("/", "\\")) or ".." in parts or ":" in parts[0]:
        raise UploadProblem(what, f"the archive member {name!r} points outside the archive")
    return root.joinpath(*parts)


def _unpack(archive: Path, root: Path, budget: list[int], what: str) -> None:
    root.mkdir()
    if archive.name.lower().endswith(".zip"):
        try:
            with zipfile.ZipFile(archive) as zf:
                members = zf.infolist()
                if len(members) > MAX_ARCHIVE_MEMBERS:
                    raise UploadProblem(what, f"the archive has {len(members)} members; at most {MAX_ARCHIVE_MEMBERS}")
                for info in members:
                    target = _member_path(root, info.filename, what)
                    if info.is_dir():
                        target.mkdir(parents=True, exist_ok=True)
                        continue
                    if (info.external_attr >> 16) & 0o170000 == 0o120000:
                        raise UploadProblem(what, f"the archive member {info.filename!r} is a link; send files only")
                    target.parent.mkdir(parents=True, exist_ok=True)
                    with zf.open(info) as src, target.open("wb") as dst:
                        _copy_limited(src, dst, budget, what)
        except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError) as exc:
            raise UploadProblem(what, f"not a readable .zip archive ({exc})") from None
        return
    try:
        with tarfile.open(archive, "r:*") as tf:
            count = 0
            for member in tf:
                count += 1
                if count > MAX_ARCHIVE_MEMBERS:
                    raise UploadProblem(what, f"the archive has more than {MAX_ARCHIVE_MEMBERS} members")
                target = _member_path(root, member.name, what)
                if member.isdir():
                    target.mkdir(parents=True, exist_ok=True)
                elif member.isfile():
                    target.parent.mkdir(parents=True, exist_ok=True)
                    src = tf.extractfile(member)
                    if src is None:  # pragma: no cover - a regular member always has data
                        continue
                    with src, target.open("wb") as dst:
                        _copy_limited(src, dst, budget, what)
                else:
                    raise UploadProblem(what, f"the archive member {member.name!r} is a link or device; send files")
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise UploadProblem(what, f"not a readable tar archive ({exc})") from None


def _dataset_root(folder: Path) -> Path:
    """The folder itself, or its one sub-folder when the archive wrapped everything in one (``dataset/...``)."""
    entries = [p for p in folder.iterdir() if not p.name.startswith(".") and p.name != "__MACOSX"]
    if len(entries) == 1 and entries[0].is_dir():
        return entries[0]
    return folder


def _clean(message: str, tmp: Path, filename: str) -> str:
    """The reader's message with the temporary folder taken out, starting with the file's name."""
    text = re.sub(re.escape(str(tmp)) + r"/(\d+/)?", "", message)
    return text if text.startswith(safe_name(filename, 0)) else f"{filename}: {text}"


def read_uploaded(
    upload: SkillUpload, files: Sequence[UploadedFile], *, unpacked_limit: int
) -> list[Any]:
    """Every file's demonstrations, in the order of the parts (blocking: call it in a thread).

    Raises
    ------
    UploadProblem
        Naming ``body.files.i``: an unknown file type, an archive that cannot be unpacked, or the reader's error
        (which names the topic, key or episode).  Nothing is returned unless every file was read.
    """
    from core.demos import load_demonstrations

    options = upload.reader_options()
    budget = [int(unpacked_limit)]
    demos: list[Any] = []
    with tempfile.TemporaryDirectory(prefix="cadence-upload-") as tmpdir:
        tmp = Path(tmpdir)
        for i, part in enumerate(files):
            what = f"body.files.{i}"
            name = safe_name(part.filename, i)
            suffix = _suffix(name)
            if not suffix:
                raise UploadProblem(
                    what,
                    f"{part.filename!r}: unknown file type; send {', '.join(_RECORDING_SUFFIXES)} files or a "
                    f"{', '.join(_ARCHIVE_SUFFIXES)} archive of a LeRobot dataset, ROS 2 bag or CSV folder",
                )
            if suffix in (".mcap", ".db3"):
                raise UploadProblem(
                    what,
                    f"{part.filename}: a ROS 2 bag's {suffix} file is read with its metadata.yaml; send the bag "
                    "folder as one .zip or .tar.gz archive",
                )
            slot = tmp / str(i)
            slot.mkdir()
            path = slot / name
            part.file.seek(0)
            with path.open("wb") as dst:
                shutil.copyfileobj(part.file, dst, 1 << 20)
            if suffix in _ARCHIVE_SUFFIXES:
                folder = slot / name[: -len(suffix)] if len(name) > len(suffix) else slot / "archive"
                try:
                    _unpack(path, folder, budget, what)
                except UploadProblem as exc:
                    raise UploadProblem(what, f"{part.filename}: {exc.message}") from None
                path.unlink()
                path = _dataset_root(folder)
            try:
                demos.extend(load_demonstrations(path, dt=upload.dt, **options))
            except CadenceError as exc:
                raise UploadProblem(what, _clean(str(exc), tmp, part.filename)) from None
            except Exception as exc:  # a reader library choking on a file that is not what its name says
                log.info("upload %s could not be read", part.filename, exc_info=True)
                detail = _clean(f"{type(exc).__name__}: {exc}", tmp, "")
                raise UploadProblem(what, f"{part.filename}: could not be read ({detail})") from None
    return demos


def upload_digest(upload: SkillUpload, files: Sequence[UploadedFile]) -> str:
    """SHA-256 over the form fields and every file's name and bytes: the body hash for ``Idempotency-Key``."""
    h = hashlib.sha256()
    h.update(json.dumps(upload.model_dump(mode="json", exclude={"files"}), sort_keys=True).encode())
    for part in files:
        h.update(b"\0file\0" + part.filename.encode("utf-8", "replace") + b"\0")
        part.file.seek(0)
        while chunk := part.file.read(1 << 20):
            h.update(chunk)
        part.file.seek(0)
    return h.hexdigest()


def demonstrations_payload(demos: Sequence[Any], names: Mapping[int, str] | None = None) -> list[dict[str, Any]]:
    """The JSON shape of ``demos`` (``Demonstration.to_dict``), for the validation a JSON body gets."""
    out = []
    for i, demo in enumerate(demos):
        item = demo.to_dict()
        item["name"] = (names or {}).get(i, demo.name)[:100]
        out.append(item)
    return out


def validation_errors(exc: ValidationError, prefix: tuple[str, ...] = ("body",)) -> list[dict[str, Any]]:
    """``exc.errors()`` with ``loc`` prefixed, as FastAPI reports body errors."""
    return [{**err, "loc": (*prefix, *err.get("loc", ()))} for err in exc.errors(include_url=False)]
