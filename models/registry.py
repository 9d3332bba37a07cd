"""The model registry: a directory of immutable, integrity-checked versions per component.

Layout (root from ``--registry``, else ``$PEGVS_REGISTRY``, else
``$XDG_DATA_HOME/pegvs/registry``, i.e. ``~/.local/share/pegvs/registry``)::

    index.json               components -> versions (with each manifest's sha256) and aliases
    events.jsonl             append-only log of publishes and promotions (forced ones marked)
    .lock                    POSIX record lock (fcntl) taken by every change of the index
    LED/1/                   one version, never changed after its publish:
        weights.pt           state_dict + model config (rebuilds the eager model)
        model.onnx           the deployment form, run by ONNX Runtime (needs no zoo code)
        metadata.json        component, version, arch, preprocessing, geometry, card, gate, ...
        metrics.json  training.json  dataset.json  MODEL_CARD.md
        manifest.json        sha256 and size of every file above (written last)

Versions published before ONNX deployment (``metadata.json`` ``format_version``
1) hold ``model.torchscript.pt`` instead of ``model.onnx``; they keep loading,
in that form.  ``vszoo export`` writes either form of any version.

References: ``LED`` (= ``LED@deployed``, what a cell should run), ``LED@ALIAS``,
``LED@latest`` (the newest version), ``LED/3``.

The deploy gate decides on the version's test figure: the in-plane RMSE on
insertions used neither in training nor in choosing the epoch
(:mod:`models._gate`).

A publish writes the version in a staging directory, then — holding the lock —
takes the next free number, moves the directory into place with one
``rename`` and replaces the index atomically (:func:`vsdata.write_atomic`), so
processes publishing at once never lose a version or corrupt the index, and a
killed publish leaves no half version.  :meth:`Registry.load` checks the
manifest against the index and every file against the manifest, so a
tampered or truncated artifact is refused.

The lock holds across machines that share the registry's filesystem where that
filesystem implements POSIX record locks (``fcntl(F_SETLKW)``) for all its clients; the
lock is taken on the whole of ``.lock``, and the kernel (or, for a crashed client, the
server's lease) releases it when its holder dies, so a killed publisher never wedges the
registry.  Qualify: local filesystems (ext4, xfs, btrfs, tmpfs) for the processes of one
machine; NFSv4 (locks are part of the protocol) and NFSv3 with the NLM lock manager
(``lockd``/``rpc.statd`` running, not mounted ``nolock``); CephFS; GlusterFS; Lustre
mounted ``-o flock``; IBM Storage Scale (GPFS); BeeGFS with
``tuneUseGlobalFileLocks``; SMB 3 mounts (byte-range locks).  Do not qualify, because
their locks are local to one client and every node would hold the lock at once: NFS
mounted ``nolock`` or ``local_lock=posix|all``, Lustre ``-o localflock``, sshfs and other
FUSE filesystems without lock forwarding.  A filesystem that refuses the lock (Lustre
``-o noflock``, NFSv3 without lockd: ``ENOLCK``) is a :class:`RegistryError`, never a
silent unlocked write.  POSIX locks (not ``flock``, which some of these emulate and some
keep local) are what the network filesystems forward; within one process they do not
exclude each other, so a process-wide mutex serialises its threads first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import fcntl
import getpass
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from models import _gate
from models._modelcard import render_model_card, render_pose_model_card
from models.errors import (
    ExportError,
    GateError,
    IntegrityError,
    ModelRefError,
    RegistryError,
    TaskError,
    TrainingError,
)
from models.preprocess import Preprocessing
from vsdata import write_atomic
from vsdata.cards import load_card
from vsdata.errors import VsdataError

if TYPE_CHECKING:  # torch loads only where a model is built, loaded or exported
    import torch

    from models.export import OnnxModel
    from models.pose import PoseRegressor, PoseTrainResult
    from models.regressor import Regressor
    from models.training import TrainResult

ENV_VAR = "PEGVS_REGISTRY"
INDEX = "index.json"
EVENTS = "events.jsonl"
LOCK = ".lock"
STAGING = ".staging"
INDEX_FORMAT = "pegvs-registry"
INDEX_VERSION = 1

WEIGHTS = "weights.pt"
ONNX = "model.onnx"
TORCHSCRIPT = "model.torchscript.pt"  # the deployment form of format-1 versions
METADATA = "metadata.json"
METRICS = "metrics.json"
TRAINING = "training.json"
DATASET = "dataset.json"
MODEL_CARD = "MODEL_CARD.md"
MANIFEST = "manifest.json"

MODEL_FORMAT_VERSION = 2  # 1: TorchScript deployment form; 2: ONNX

IN_PLANE = "in-plane"  # metadata "task": absent in versions before the pose task
POSE = "pose"  # the pose regressor (models.pose): the eye-in-hand view -> (c0tc, thetau)
POSE_IO = ("images", "pose")  # the pose model's ONNX input and output

DEPLOYED = "deployed"
LATEST = "latest"  # virtual alias: the newest version
DEPLOY_FORM = "deployed"  # Registry.load's default: the form the version deploys
FORMS = (DEPLOY_FORM, "onnx", "torchscript", "eager")
_FORM_FILES = {"onnx": ONNX, "torchscript": TORCHSCRIPT}

_COMPONENT = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"
_ALIAS = r"[a-z][a-z0-9_-]{0,31}"
_REF = re.compile(rf"^(?P<component>{_COMPONENT})(?:/(?P<version>[0-9]+)|@(?P<alias>{_ALIAS}))?$")
REF_HELP = "COMPONENT, COMPONENT@ALIAS or COMPONENT/VERSION (e.g. LED, LED@deployed, LED/3)"


_PROCESS_LOCK = threading.Lock()
"""Serialises the threads of one process before the registry's file lock (see ``_locked``)."""


def default_root() -> Path:
    """The registry used without ``--registry``: ``$PEGVS_REGISTRY``, else the XDG data dir."""
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR])
    data_home = os.environ.get("XDG_DATA_HOME") or os.path.join(Path.home(), ".local", "share")
    return Path(data_home) / "pegvs" / "registry"


@dataclass(frozen=True)
class ModelRef:
    """A parsed reference: a component and either a version, an alias, or neither (deployed)."""

    component: str
    version: int | None = None
    alias: str | None = None

    @classmethod
    def parse(cls, text: str) -> ModelRef:
        """Parse ``LED``, ``LED@alias`` or ``LED/3``; anything else: :class:`ModelRefError`."""
        match = _REF.match(text) if isinstance(text, str) else None
        if match is None:
            raise ModelRefError(f"bad model reference {text!r}: expected {REF_HELP}")
        version = match["version"]
        if version is not None and int(version) < 1:
            raise ModelRefError(f"bad model reference {text!r}: versions start at 1")
        return cls(match["component"], int(version) if version else None, match["alias"])

    def __str__(self) -> str:
        if self.version is not None:
            return f"{self.component}/{self.version}"
        return f"{self.component}@{self.alias or DEPLOYED}"


@dataclass(frozen=True)
class VersionRow:
    """One version as :meth:`Registry.list_versions` lists it (the index's record of it).

    ``val_rmse_mm`` chose the best epoch; ``test_rmse_mm`` (None for a version
    trained without test insertions, or published before they existed) is the
    deploy-gate figure.  ``passes_gate`` is the decision recorded at training on
    that figure (False where there is none: the gate refuses such a version).
    """

    component: str
    version: int
    ref: str
    arch: str | None
    val_rmse_mm: float | None
    test_rmse_mm: float | None
    gate_threshold_mm: float | None
    passes_gate: bool | None
    aliases: tuple[str, ...]
    created: str | None
    # "pose" for a pose model (models.pose): val/test_rmse_mm and gate_threshold_mm are then
    # its lateral RMSE on the fine draw and the card's gate_translation; its rotation beside
    task: str = "in-plane"
    test_rotation_rmse_deg: float | None = None


@dataclass(frozen=True)
class GateDecision:
    """The deploy gate on one version: its test figure against the card's threshold now.

    ``note`` says why a version without a test figure cannot pass.
    """

    ref: str
    val_rmse_mm: float | None
    test_rmse_mm: float | None
    threshold_mm: float
    threshold_source: str
    passed: bool
    note: str | None = None
    # a pose model's gate (models.pose): val/test_rmse_mm and threshold_mm are the lateral
    # RMSE and its threshold; the rotation RMSE (6-DOF, or rz for dof 4) beside them
    task: str = "in-plane"
    rotation_deg: float | None = None
    rotation_threshold_deg: float | None = None
    dof: int | None = None

    def describe(self) -> str:
        """One line: both figures and the decision."""
        val = f"{self.val_rmse_mm:.4f} mm" if self.val_rmse_mm is not None else "n/a"
        if self.task == POSE:
            if self.test_rmse_mm is None or self.rotation_deg is None:
                return f"{self.ref}: val lateral {val}, test n/a ({self.note})"
            verdict = "pass" if self.passed else "do not pass"
            rot = "rotation" if self.dof == 6 else "rz"
            return (
                f"{self.ref}: test lateral RMSE {self.test_rmse_mm:.4f} mm and {rot} RMSE"
                f" {self.rotation_deg:.4f} deg (fine draw; val lateral {val}) {verdict} the gate"
                f" {self.threshold_mm:.4f} mm / {self.rotation_threshold_deg:.4f} deg"
                f" ({self.threshold_source})"
            )
        if self.test_rmse_mm is None:
            return f"{self.ref}: val {val}, test n/a ({self.note})"
        verdict = "below" if self.passed else "not below"
        return (
            f"{self.ref}: test in-plane RMSE {self.test_rmse_mm:.4f} mm (val {val}) is {verdict}"
            f" the gate {self.threshold_mm:.4f} mm ({self.threshold_source})"
        )


@dataclass(frozen=True)
class Promotion:
    """An alias set by :meth:`Registry.promote` (what the index records, with the ref)."""

    component: str
    alias: str
    ref: str
    version: int
    set_at: str
    forced: bool
    previous: int | None
    gate: GateDecision | None = None
    reason: str | None = None


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def _jsonable(obj: Any) -> Any:
    """Numbers and arrays as plain JSON (NaN/inf as null)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


class Registry:
    """A registry directory; see the module docstring for the layout and the guarantees."""

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = Path(root) if root is not None else default_root()

    def __repr__(self) -> str:
        return f"Registry({str(self.root)!r})"

    # --- index and lock ---------------------------------------------------------
    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        """Hold the registry's lock (see the module docstring: which filesystems qualify).

        The process-wide mutex comes first: POSIX record locks do not exclude the threads
        of one process, and closing any descriptor of ``.lock`` would drop them.
        """
        with _PROCESS_LOCK:
            try:
                self.root.mkdir(parents=True, exist_ok=True)
                fd = os.open(self.root / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise RegistryError(
                    f"{self.root}: cannot open the registry: {exc.strerror}"
                ) from None
            try:
                try:
                    fcntl.lockf(fd, fcntl.LOCK_EX)
                except OSError as exc:
                    raise RegistryError(
                        f"{self.root}: its filesystem refuses the registry's lock"
                        f" ({exc.strerror}); see models.registry for the filesystems that"
                        " qualify"
                    ) from None
                try:
                    yield
                finally:
                    fcntl.lockf(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

    def check_writable(self) -> None:
        """Refuse (:class:`RegistryError`, one line) a registry this process cannot publish
        to: the root cannot be made, written, or locked."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=self.root, prefix=".probe."):
                pass
        except OSError as exc:
            raise RegistryError(
                f"registry {self.root} is not writable here: {exc.strerror or exc}"
            ) from None
        with self._locked():
            pass

    def _require(self) -> None:
        if not (self.root / INDEX).is_file():
            hint = f" (set --registry or ${ENV_VAR})"
            raise RegistryError(f"no registry at {self.root}: it has no {INDEX}{hint}")

    def _read_index(self) -> dict[str, Any]:
        path = self.root / INDEX
        if not path.exists():
            return {"format": INDEX_FORMAT, "version": INDEX_VERSION, "components": {}}
        try:
            index = json.loads(path.read_bytes())
        except (OSError, json.JSONDecodeError) as exc:
            raise RegistryError(f"{path}: unreadable index: {exc}") from None
        if not isinstance(index, dict) or index.get("format") != INDEX_FORMAT:
            raise RegistryError(f"{path}: not a pegvs registry index")
        if index.get("version") != INDEX_VERSION:
            raise RegistryError(f"{path}: index version {index.get('version')!r} is not supported")
        if not isinstance(index.get("components"), dict):
            raise RegistryError(f"{path}: malformed index (no components table)")
        return index

    def _write_index(self, index: dict[str, Any]) -> None:
        try:
            write_atomic(self.root / INDEX, _json_bytes(index))
        except OSError as exc:
            raise RegistryError(f"{self.root}: cannot write the index: {exc.strerror}") from None

    def _log(self, event: dict[str, Any]) -> None:
        record = {"at": _now(), "user": getpass.getuser(), "pid": os.getpid(), **event}
        with open(self.root / EVENTS, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(record, sort_keys=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    # --- references ---------------------------------------------------------------
    def _entry(self, index: dict[str, Any], component: str) -> dict[str, Any]:
        entry = index["components"].get(component)
        if entry is None:
            known = ", ".join(sorted(index["components"])) or "none"
            raise ModelRefError(
                f"no component {component!r} in registry {self.root} (components: {known})"
            )
        return dict(entry)

    def _resolve(self, index: dict[str, Any], ref: str | ModelRef) -> tuple[str, int]:
        parsed = ref if isinstance(ref, ModelRef) else ModelRef.parse(ref)
        entry = self._entry(index, parsed.component)
        versions = sorted(int(v) for v in entry["versions"])
        listed = ", ".join(map(str, versions)) or "none"
        if parsed.version is not None:
            if parsed.version not in versions:
                raise ModelRefError(
                    f"{parsed.component} has no version {parsed.version} (versions: {listed})"
                )
            return parsed.component, parsed.version
        alias = parsed.alias or DEPLOYED
        if alias == LATEST:
            if not versions:
                raise ModelRefError(f"{parsed.component} has no versions")
            return parsed.component, versions[-1]
        aliases = entry.get("aliases", {})
        if alias not in aliases:
            names = ", ".join(sorted(aliases)) or "none"
            hint = f"; promote one with: vszoo promote {parsed.component}/N {alias}"
            raise ModelRefError(
                f"{parsed.component} has no {alias!r} version"
                f" (aliases: {names}; versions: {listed}){hint}"
            )
        return parsed.component, int(aliases[alias]["version"])

    def resolve(self, ref: str | ModelRef) -> tuple[str, int]:
        """``(component, version)`` that ``ref`` names now."""
        self._require()
        return self._resolve(self._read_index(), ref)

    # --- reading ---------------------------------------------------------------------
    def _version_dir(self, component: str, version: int) -> Path:
        return self.root / component / str(version)

    def _read_files(self, component: str, version: int, entry: dict[str, Any]) -> dict[str, bytes]:
        """Every file of a version, checked against the manifest, the manifest against the index."""
        ref = f"{component}/{version}"
        folder = self._version_dir(component, version)
        try:
            raw = (folder / MANIFEST).read_bytes()
        except OSError:
            raise IntegrityError(f"{ref}: {MANIFEST} is missing") from None
        if _sha256(raw) != entry["manifest_sha256"]:
            raise IntegrityError(f"{ref}: {MANIFEST} does not match the index (tampered?)")
        manifest = json.loads(raw)
        out: dict[str, bytes] = {}
        for name, spec in sorted(manifest["files"].items()):
            try:
                data = (folder / name).read_bytes()
            except OSError:
                raise IntegrityError(f"{ref}: {name} is missing") from None
            if len(data) != spec["size"]:
                raise IntegrityError(
                    f"{ref}: {name} is truncated or altered"
                    f" ({len(data)} bytes, expected {spec['size']})"
                )
            if _sha256(data) != spec["sha256"]:
                raise IntegrityError(f"{ref}: {name} fails its sha256 check (tampered?)")
            out[name] = data
        return out

    def metadata(self, ref: str | ModelRef) -> dict[str, Any]:
        """The checked metadata record of the version ``ref`` names (with its aliases)."""
        self._require()
        index = self._read_index()
        component, version = self._resolve(index, ref)
        entry = index["components"][component]
        files = self._read_files(component, version, entry["versions"][str(version)])
        meta: dict[str, Any] = json.loads(files[METADATA])
        meta["aliases"] = sorted(
            a for a, v in entry.get("aliases", {}).items() if v["version"] == version
        )
        meta["alias_records"] = {
            a: v for a, v in entry.get("aliases", {}).items() if v["version"] == version
        }
        meta["files"] = {name: len(data) for name, data in files.items()}
        return meta

    def load(self, ref: str | ModelRef, form: str = DEPLOY_FORM) -> Regressor:
        """The deployable regressor of ``ref``, after checking the sha256 of every file.

        ``form="deployed"`` (the default) runs the form the version deploys:
        ONNX under ONNX Runtime, or TorchScript for a version published before
        ONNX deployment.  ``"onnx"`` and ``"torchscript"`` ask for that stored
        file; ``"eager"`` rebuilds the network from ``weights.pt``.  A pose model
        is refused (:class:`TaskError`): see :meth:`load_pose`.
        """
        _, meta, module, form = self._load_module(ref, form, IN_PLANE)
        from models.regressor import Regressor

        preprocessing = Preprocessing.from_dict(meta["preprocessing"])
        return Regressor(module, preprocessing, meta, form=form)

    def load_pose(self, ref: str | ModelRef, form: str = DEPLOY_FORM) -> PoseRegressor:
        """The pose model of ``ref`` (``LED-pose``, ``LED-pose/1``), every file's sha256
        checked, as :meth:`load` does; an in-plane regressor is refused (:class:`TaskError`).
        ``form``: ``deployed``/``onnx`` (ONNX Runtime) or ``eager``."""
        _, meta, module, form = self._load_module(ref, form, POSE)
        from models.pose import PosePreprocessing, PoseRegressor

        return PoseRegressor(
            module, PosePreprocessing.from_dict(meta["preprocessing"]), meta, form=form
        )

    def _load_module(
        self, ref: str | ModelRef, form: str, task: str
    ) -> tuple[str, dict[str, Any], Any, str]:
        """``(ref, metadata, module, form)`` of a checked version of ``task``."""
        if form not in FORMS:
            raise RegistryError(f"unknown form {form!r} (known: {', '.join(FORMS)})")
        self._require()
        index = self._read_index()
        component, version = self._resolve(index, ref)
        entry = index["components"][component]
        files = self._read_files(component, version, entry["versions"][str(version)])
        meta = json.loads(files[METADATA])
        meta["aliases"] = sorted(
            a for a, v in entry.get("aliases", {}).items() if v["version"] == version
        )
        name = f"{component}/{version}"
        if task_of(meta) != task:
            raise _wrong_task(name, meta, task)
        if form == DEPLOY_FORM:
            form = _deploy_form(meta, files)
        from models.export import OnnxModel, load_torchscript

        module: torch.nn.Module | OnnxModel
        if form == "eager":
            module = self._eager(files[WEIGHTS], name, task)
        else:
            stored = _FORM_FILES[form]
            if stored not in files:
                has = ", ".join(f for f, n in _FORM_FILES.items() if n in files)
                raise RegistryError(
                    f"{name} stores no {form} form (it has: {has}, eager);"
                    f" write one with: vszoo export {name} --format {form} --out FILE"
                )
            try:
                if form == "onnx":
                    module = OnnxModel(files[ONNX], input_name=_input_name(task))
                else:
                    module = load_torchscript(files[TORCHSCRIPT])
            except ExportError as exc:
                raise IntegrityError(f"{name}: {exc}") from None
        return name, meta, module, form

    @staticmethod
    def _eager(weights: bytes, ref: str, task: str = IN_PLANE) -> torch.nn.Module:
        import torch

        from models.architectures import DeployModule, PoseDeployModule, model_from_config

        try:
            payload = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
            net = model_from_config(payload["model_config"])
            net.load_state_dict(payload["state_dict"])
        except Exception as exc:
            raise IntegrityError(f"{ref}: {WEIGHTS} does not load: {exc}") from None
        return (PoseDeployModule(net) if task == POSE else DeployModule(net)).eval()

    def list_versions(self) -> list[VersionRow]:
        """One row per version: component, version, arch, val and test error, gate, aliases."""
        self._require()
        index = self._read_index()
        rows = []
        for component in sorted(index["components"]):
            entry = index["components"][component]
            aliases = entry.get("aliases", {})
            for v in sorted(entry["versions"], key=int):
                info = entry["versions"][v]
                test = _number(info.get("test_rmse_mm"))
                # a version without a test figure (format 1 gated on val) does not pass now
                passes = info.get("passes_gate") if test is not None else False
                rows.append(
                    VersionRow(
                        component=component,
                        version=int(v),
                        ref=f"{component}/{v}",
                        arch=info.get("arch"),
                        val_rmse_mm=_number(info.get("val_rmse_mm")),
                        test_rmse_mm=test,
                        gate_threshold_mm=_number(info.get("gate_threshold_mm")),
                        passes_gate=passes if isinstance(passes, bool) else None,
                        aliases=tuple(
                            sorted(a for a, rec in aliases.items() if rec["version"] == int(v))
                        ),
                        created=info.get("created"),
                        task=str(info.get("task", IN_PLANE)),
                        test_rotation_rmse_deg=_number(info.get("test_rotation_rmse_deg")),
                    )
                )
        return rows

    def components(self) -> list[str]:
        """Components with at least one version."""
        self._require()
        return sorted(self._read_index()["components"])

    def aliases(self, component: str) -> dict[str, dict[str, Any]]:
        """The alias records of a component (version, when, forced, gate)."""
        self._require()
        entry = self._entry(self._read_index(), component)
        return {k: dict(v) for k, v in entry.get("aliases", {}).items()}

    def events(self) -> list[dict[str, Any]]:
        """The publish / promote log, oldest first."""
        path = self.root / EVENTS
        if not path.exists():
            return []
        return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]

    # --- publishing ----------------------------------------------------------------------
    def publish(
        self, result: TrainResult | PoseTrainResult, *, alias: str | None = "candidate"
    ) -> VersionRow:
        """Store ``result`` as the component's next version; point ``alias`` at it (None: none).

        A pose model (:func:`models.pose.train_pose`) is stored as ``COMPONENT-pose`` with
        the same files, model card, manifest and hashes; its deployed form maps the view
        ``images uint8 [B, r, r, 3]`` to ``pose [B, 6]``.

        The ``deployed`` alias is never set here: that goes through the gate in
        :meth:`promote`.  The deployment form is ONNX, checked against the eager
        model before anything is written.  Returns the version's row (as
        :meth:`list_versions` gives it).
        """
        self._check_new_alias(alias, "publish")
        if getattr(result, "task", IN_PLANE) == POSE:
            return self._publish_pose(cast("PoseTrainResult", result), alias)
        result = cast("TrainResult", result)
        component = result.component
        if not re.fullmatch(_COMPONENT, component):
            raise RegistryError(
                f"component name {component!r} cannot be stored (letters, digits, _.-)"
            )
        deploy = result.deploy_module()
        import torch

        from models.export import OnnxModel, check_equal, onnx_bytes
        from models.regressor import geometry_record

        pre = result.preprocessing
        onnx = onnx_bytes(deploy, pre.n_cameras, pre.resolution)
        check_equal(deploy, OnnxModel(onnx), pre.n_cameras, pre.resolution, "ONNX")
        weights = io.BytesIO()
        torch.save(
            {"model_config": result.model_config, "state_dict": result.model.state_dict()}, weights
        )
        metrics = _jsonable(result.metrics)
        training = _jsonable(
            {
                "config": result.config.to_dict(),
                "model_config": result.model_config,
                "history": result.history,
            }
        )
        dataset = _jsonable({**result.dataset, "info": result.info.to_dict()})
        files = {
            WEIGHTS: weights.getvalue(),
            ONNX: onnx,
            METRICS: _json_bytes(metrics),
            TRAINING: _json_bytes(training),
            DATASET: _json_bytes(dataset),
        }
        info = result.info
        meta_base = {
            "format": "pegvs-model",
            "format_version": MODEL_FORMAT_VERSION,
            "component": component,
            "arch": result.config.arch,
            "model_config": result.model_config,
            "preprocessing": result.preprocessing.to_dict(),
            "geometry": geometry_record(info.U, info.f, info.z, info.l, info.h),
            "cameras": [c.to_dict() for c in info.cameras],
            "metrics": metrics,
            "card": result.card,
            "dataset": {
                k: dataset[k]
                for k in ("fingerprint", "source", "split_source", "train", "val", "test", "root")
            },
            "training": training["config"],
            "forms": {"onnx": ONNX, "weights": WEIGHTS},
            "deploy_form": "onnx",
            "torch_version": torch.__version__,
        }
        row = {
            "arch": meta_base["arch"],
            "val_rmse_mm": metrics.get("val_rmse_mm"),
            "test_rmse_mm": metrics.get("test_rmse_mm"),
            "gate_threshold_mm": metrics.get("gate_threshold_mm"),
            "passes_gate": metrics.get("passes_gate"),
        }
        return self._store(component, files, meta_base, row, alias)

    def _publish_pose(self, result: PoseTrainResult, alias: str | None) -> VersionRow:
        """:meth:`publish` of a pose model."""
        component = result.registry_name
        if not re.fullmatch(_COMPONENT, component):
            raise RegistryError(
                f"component name {component!r} cannot be stored (letters, digits, _.-)"
            )
        import torch

        from models.export import OnnxModel, check_equal, onnx_bytes

        deploy = result.deploy_module()
        r = result.preprocessing.resolution
        shape = (r, r, 3)
        onnx = onnx_bytes(deploy, 1, r, sample_shape=shape, names=POSE_IO, example_batch=2)
        check_equal(
            deploy, OnnxModel(onnx, input_name=POSE_IO[0]), 1, r, "ONNX", sample_shape=shape
        )
        weights = io.BytesIO()
        torch.save(
            {"model_config": result.model_config, "state_dict": result.model.state_dict()}, weights
        )
        metrics = _jsonable(result.metrics)
        training = _jsonable(
            {
                "config": result.training_record(),
                "model_config": result.model_config,
                "history": result.history,
            }
        )
        dataset = _jsonable({**result.dataset, "info": result.info.to_dict()})
        files = {
            WEIGHTS: weights.getvalue(),
            ONNX: onnx,
            METRICS: _json_bytes(metrics),
            TRAINING: _json_bytes(training),
            DATASET: _json_bytes(dataset),
        }
        info = result.info
        meta_base = {
            "format": "pegvs-model",
            "format_version": MODEL_FORMAT_VERSION,
            "task": POSE,
            "component": component,
            "arch": result.config.arch,
            "model_config": result.model_config,
            "preprocessing": result.preprocessing.to_dict(),
            "io": {"input": POSE_IO[0], "output": POSE_IO[1]},
            "reference": {
                "camera": info.camera.to_dict(),
                "plane": {"n": info.n.tolist(), "d": info.d, "frame": "c0"},
            },
            "metrics": metrics,
            "card": result.card,
            "dataset": {
                k: dataset[k]
                for k in ("fingerprint", "source", "split_source", "train", "val", "test", "root")
            },
            "training": training["config"],
            "forms": {"onnx": ONNX, "weights": WEIGHTS},
            "deploy_form": "onnx",
            "torch_version": torch.__version__,
        }
        row = {
            "task": POSE,
            "arch": meta_base["arch"],
            "val_rmse_mm": metrics.get("val_lateral_rmse_mm"),
            "test_rmse_mm": metrics.get("test_lateral_rmse_mm"),
            "test_rotation_rmse_deg": metrics.get(_pose_rotation_key(metrics)),
            "gate_threshold_mm": metrics.get("gate_translation_mm"),
            "passes_gate": metrics.get("passes_gate"),
        }
        return self._store(component, files, meta_base, row, alias)

    def _store(
        self,
        component: str,
        files: dict[str, bytes],
        meta_base: dict[str, Any],
        row: dict[str, Any],
        alias: str | None,
        event: dict[str, Any] | None = None,
    ) -> VersionRow:
        """Stage ``files``, then under the lock number the version, write its metadata, model
        card and manifest, move it into place and record ``row`` in the index (and ``event``,
        default a ``publish``, in the log)."""
        staging_root = self.root / STAGING
        try:
            staging_root.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=f"{component}.", dir=staging_root))
            staging.chmod(0o755)
        except OSError as exc:
            raise RegistryError(
                f"{self.root}: cannot write to the registry: {exc.strerror}"
            ) from None
        try:
            for name, data in files.items():  # the big files, before taking the lock
                (staging / name).write_bytes(data)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        with self._locked():
            try:
                index = self._read_index()
                entry = index["components"].setdefault(component, {"versions": {}, "aliases": {}})
                version = self._next_version(component, entry)
                meta = {**meta_base, "version": version, "created": _now()}
                extra = {
                    METADATA: _json_bytes(_jsonable(meta)),
                    MODEL_CARD: (
                        render_pose_model_card(meta)
                        if meta.get("task") == POSE
                        else render_model_card(meta)
                    ).encode(),
                }
                for name, data in extra.items():
                    (staging / name).write_bytes(data)
                listing = {**files, **extra}
                manifest = _json_bytes(
                    {
                        "component": component,
                        "version": version,
                        "files": {
                            n: {"sha256": _sha256(d), "size": len(d)}
                            for n, d in sorted(listing.items())
                        },
                    }
                )
                (staging / MANIFEST).write_bytes(manifest)
                for path in staging.iterdir():
                    with open(path, "rb") as fh:
                        os.fsync(fh.fileno())
                    path.chmod(0o444)
                (self.root / component).mkdir(exist_ok=True)
                os.rename(
                    staging, self._version_dir(component, version)
                )  # never onto an existing one
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
            entry["versions"][str(version)] = {
                "manifest_sha256": _sha256(manifest),
                "created": meta["created"],
                **row,
            }
            if alias is not None:
                entry["aliases"][alias] = {
                    "version": version,
                    "set_at": meta["created"],
                    "forced": False,
                }
            self._write_index(index)
            self._log(
                {
                    **(event or {"event": "publish"}),
                    "ref": f"{component}/{version}",
                    "alias": alias,
                }
            )
        return next(r for r in self.list_versions() if r.ref == f"{component}/{version}")

    def copy_from(
        self, source: Registry, ref: str | ModelRef, *, alias: str | None = None
    ) -> VersionRow:
        """Store the version ``ref`` names in ``source`` as this registry's next version of its
        component; point ``alias`` at it (None: none).

        What a cell does with a model trained elsewhere.  Every file is checked against the
        source's manifest and index first; the weights, deployed form, metrics and training
        record are copied byte for byte, and the metadata records where the copy came from
        (registry, ref, manifest sha256).  The ``deployed`` alias goes through
        :meth:`promote` here as everywhere.
        """
        self._check_new_alias(alias, "copy")
        source._require()
        if source.root.resolve() == self.root.resolve():
            raise RegistryError(f"{self.root}: a version cannot be copied into its own registry")
        index = source._read_index()
        component, version = source._resolve(index, ref)
        record = index["components"][component]["versions"][str(version)]
        files = source._read_files(component, version, record)
        meta = json.loads(files.pop(METADATA))
        for generated in (MODEL_CARD, MANIFEST):
            files.pop(generated, None)
        origin = {
            "registry": str(source.root.resolve()),
            "ref": f"{component}/{version}",
            "manifest_sha256": record["manifest_sha256"],
            "created": meta.pop("created", None),
        }
        meta.pop("version", None)
        meta["copied_from"] = origin
        row = {k: v for k, v in record.items() if k not in ("manifest_sha256", "created")}
        event = {"event": "copy", "source": f"{origin['registry']}:{origin['ref']}"}
        return self._store(component, files, meta, row, alias, event)

    def _next_version(self, component: str, entry: dict[str, Any]) -> int:
        """One past every version in the index and on disk (skips an interrupted publish too)."""
        taken = {int(v) for v in entry["versions"]}
        folder = self.root / component
        if folder.is_dir():
            taken |= {int(p.name) for p in folder.iterdir() if p.name.isdigit()}
        return max(taken, default=0) + 1

    # --- aliases and the gate --------------------------------------------------------------
    def _check_new_alias(self, alias: str | None, verb: str) -> None:
        """An alias a new version may get as it is stored: well-formed, not ``deployed``."""
        if alias is None:
            return
        self.check_alias(alias)
        if alias == DEPLOYED:
            raise GateError(f"{verb} cannot set 'deployed'; use promote (it applies the gate)")

    @staticmethod
    def check_alias(alias: str) -> None:
        """Refuse a malformed alias name, or ``latest`` (virtual)."""
        if not isinstance(alias, str) or not re.fullmatch(_ALIAS, alias):
            raise RegistryError(
                f"bad alias {alias!r}: use lower-case letters, digits, '_' and '-',"
                " starting with a letter"
            )
        if alias == LATEST:
            raise RegistryError("'latest' always names the newest version; it cannot be set")

    def gate(self, ref: str | ModelRef) -> GateDecision:
        """The deploy-gate decision for a version: its test error against the card's threshold.

        The threshold comes from the card the model was trained with, re-read
        now (so a tightened gate applies), else the card of that name, else the
        threshold recorded at training.  A version with no test figure does not
        pass (``note`` says why): the val figure chose its epoch, so it is not
        an estimate of the error on new insertions.
        """
        meta = self.metadata(ref)
        if task_of(meta) == POSE:
            return self._pose_gate(meta)
        card = meta["card"]
        threshold_m, source = float(card["gate_threshold_m"]), "recorded at training"
        for where in (card.get("path"), meta["component"]):
            if not where or (where == card.get("path") and not Path(where).is_file()):
                continue
            try:
                loaded = load_card(where)
            except VsdataError:
                continue
            if loaded.name == meta["component"]:
                threshold_m, source = loaded.gate_threshold, f"card {loaded.path}"
                break
        metrics = meta["metrics"]
        test = _gate.figure(metrics)
        return GateDecision(
            ref=f"{meta['component']}/{meta['version']}",
            val_rmse_mm=_number(metrics.get("val_rmse_mm")),
            test_rmse_mm=test,
            threshold_mm=threshold_m * 1e3,
            threshold_source=source,
            passed=_gate.passes(test, threshold_m * 1e3),
            note=None if test is not None else _gate.NO_TEST_FIGURE,
        )

    @staticmethod
    def _pose_gate(meta: dict[str, Any]) -> GateDecision:
        """:meth:`gate` of a pose model: the card's ``[eye_in_hand]`` thresholds re-read now
        (else those recorded at training) against the fine draw's test figures."""
        card, metrics = meta["card"], meta["metrics"]
        translation = float(card["gate_translation_mm"])
        rotation, source = float(card["gate_rotation_deg"]), "recorded at training"
        for where in (card.get("path"), card.get("name")):
            if not where or (where == card.get("path") and not Path(where).is_file()):
                continue
            try:
                loaded = load_card(where)
                if loaded.name == card.get("name"):
                    translation, rotation = _gate.card_gate(loaded)
                    source = f"card {loaded.path}"
                    break
            except (VsdataError, TrainingError):
                continue
        dof = int(metrics.get("gate_dof", 6))
        figures = {
            "lateral_rmse_mm": _number(metrics.get("test_lateral_rmse_mm")),
            "rotation_rmse_deg": _number(metrics.get("test_rotation_rmse_deg")),
            "rz_rmse_deg": _number(metrics.get("test_rz_rmse_deg")),
        }
        decision = _gate.pose_gate(
            {k: v for k, v in figures.items() if v is not None}, translation, rotation, dof
        )
        missing = decision.lateral_mm is None or decision.rotation_deg is None
        return GateDecision(
            ref=f"{meta['component']}/{meta['version']}",
            val_rmse_mm=_number(metrics.get("val_lateral_rmse_mm")),
            test_rmse_mm=decision.lateral_mm,
            threshold_mm=translation,
            threshold_source=source,
            passed=decision.passed,
            note=metrics.get("gate_note") or ("no test figures" if missing else None),
            task=POSE,
            rotation_deg=decision.rotation_deg,
            rotation_threshold_deg=rotation,
            dof=dof,
        )

    def promote(
        self, ref: str | ModelRef, alias: str, *, force: bool = False, reason: str | None = None
    ) -> Promotion:
        """Point ``alias`` at the version ``ref`` names; ``deployed`` must pass the gate (or force).

        A forced promotion is recorded in the alias record and the event log.
        """
        self.check_alias(alias)
        component, version = self.resolve(ref)
        decision = self.gate(f"{component}/{version}") if alias == DEPLOYED else None
        if decision is not None and not decision.passed and not force:
            if decision.task == POSE:
                raise GateError(
                    f"{component}/{version} fails the pose gate: {decision.describe()};"
                    " build a larger dataset or train longer, or use --force"
                )
            if decision.test_rmse_mm is None:
                raise GateError(
                    f"{component}/{version} cannot pass the deploy gate: {decision.note};"
                    f" {_gate.NO_TEST_HINT}"
                )
            raise GateError(
                f"{component}/{version} fails the deploy gate: test in-plane error"
                f" {decision.test_rmse_mm:.4f} mm (val {_mm(decision.val_rmse_mm)}) is not below"
                f" {decision.threshold_mm:.4f} mm ({decision.threshold_source});"
                " collect more data and retrain, or use --force"
            )
        with self._locked():
            index = self._read_index()
            entry = index["components"][component]
            if str(version) not in entry["versions"]:
                raise ModelRefError(f"{component} has no version {version}")
            previous = entry.get("aliases", {}).get(alias, {}).get("version")
            forced = bool(force and decision is not None and not decision.passed)
            promotion = Promotion(
                component=component,
                alias=alias,
                ref=f"{component}/{version}",
                version=version,
                set_at=_now(),
                forced=forced,
                previous=previous,
                gate=decision,
                reason=reason or None,
            )
            record: dict[str, Any] = {
                "version": version,
                "set_at": promotion.set_at,
                "forced": forced,
                "previous": previous,
            }
            if decision is not None:
                record["gate"] = dataclasses.asdict(decision)
            if reason:
                record["reason"] = reason
            entry.setdefault("aliases", {})[alias] = record
            self._write_index(index)
            self._log(
                {
                    "event": "promote",
                    "ref": f"{component}/{version}",
                    "alias": alias,
                    "forced": forced,
                    "previous": previous,
                    "reason": reason,
                }
            )
        return promotion

    # --- integrity and export ----------------------------------------------------------------
    def verify(self) -> list[str]:
        """Every problem, one line each: integrity of every version, index vs disk, aliases."""
        self._require()
        problems: list[str] = []
        try:
            index = self._read_index()
        except RegistryError as exc:
            return [str(exc)]
        for component, entry in sorted(index["components"].items()):
            versions = entry.get("versions", {})
            for v, info in sorted(versions.items(), key=lambda kv: int(kv[0])):
                try:
                    files = self._read_files(component, int(v), info)
                except IntegrityError as exc:
                    problems.append(str(exc))
                    continue
                listed = set(files) | {MANIFEST}
                folder = self._version_dir(component, int(v))
                extra = sorted(p.name for p in folder.iterdir() if p.name not in listed)
                if extra:
                    problems.append(f"{component}/{v}: unlisted file {extra[0]!r}")
            for alias, record in sorted(entry.get("aliases", {}).items()):
                if str(record.get("version")) not in versions:
                    problems.append(
                        f"{component}@{alias}: points at missing version {record.get('version')}"
                    )
            folder = self.root / component
            if folder.is_dir():
                for p in sorted(folder.iterdir()):
                    if p.name.isdigit() and p.name not in versions:
                        problems.append(
                            f"{component}/{p.name}: on disk but not in the index"
                            " (interrupted publish?)"
                        )
        return problems

    def export(self, ref: str | ModelRef, fmt: str, out: str | os.PathLike[str]) -> Path:
        """Write the version's deployment form as ``onnx`` or ``torchscript`` to ``out``.

        A stored form is copied (after its sha256 check); the other is made from
        the checked weights and compared with the eager model first.
        """
        from models.export import (
            FORMATS,
            OnnxModel,
            check_equal,
            load_torchscript,
            onnx_bytes,
            torchscript_bytes,
            write_export,
        )

        if fmt not in FORMATS:
            raise ExportError(f"unknown export format {fmt!r} (known: {', '.join(FORMATS)})")
        self._require()
        index = self._read_index()
        component, version = self._resolve(index, ref)
        entry = index["components"][component]
        files = self._read_files(component, version, entry["versions"][str(version)])
        stored = _FORM_FILES[fmt]
        if stored in files:
            data = files[stored]
        else:
            meta = json.loads(files[METADATA])
            task = task_of(meta)
            if task == POSE:  # the view [r, r, 3] -> (c0tc, thetau)
                r = int(meta["preprocessing"]["resolution"])
                cams, shape, names = 1, (r, r, 3), POSE_IO
            else:
                pre = Preprocessing.from_dict(meta["preprocessing"])
                r, cams, shape, names = pre.resolution, pre.n_cameras, None, ("crops", "y")
            module = self._eager(files[WEIGHTS], f"{component}/{version}", task)
            if fmt == "onnx":
                data = onnx_bytes(
                    module,
                    cams,
                    r,
                    sample_shape=shape,
                    names=names,
                    example_batch=2 if shape else 1,
                )
                check_equal(
                    module,
                    OnnxModel(data, input_name=names[0]),
                    cams,
                    r,
                    "ONNX",
                    sample_shape=shape,
                )
            else:
                data = torchscript_bytes(module)
                check_equal(
                    module, load_torchscript(data), cams, r, "TorchScript", sample_shape=shape
                )
        return write_export(data, out)


def _mm(value: float | None) -> str:
    return f"{value:.4f} mm" if value is not None else "n/a"


def _pose_rotation_key(metrics: dict[str, Any]) -> str:
    """The gate's rotation figure of a pose model's metrics (6-DOF rotation, or rz)."""
    return "test_rz_rmse_deg" if metrics.get("gate_dof") == 4 else "test_rotation_rmse_deg"


def _input_name(task: str) -> str:
    return POSE_IO[0] if task == POSE else "crops"


def task_of(meta: dict[str, Any]) -> str:
    """The task of a version's metadata (versions before the pose task: in-plane)."""
    return str(meta.get("task", IN_PLANE))


def _wrong_task(ref: str, meta: dict[str, Any], wanted: str) -> TaskError:
    """The one-line refusal of a model of the other task."""
    if wanted == IN_PLANE:
        return TaskError(
            f"{ref} is a pose model (the eye-in-hand view -> (c0tc, thetau)), not an in-plane"
            " regressor; load it with Registry.load_pose (models.load_pose)"
        )
    cams = meta.get("preprocessing", {}).get("n_cameras", "?")
    return TaskError(
        f"{ref} is an in-plane regressor (crops of {cams} cameras -> y), not a pose model;"
        " load it with Registry.load"
    )


def _deploy_form(meta: dict[str, Any], files: dict[str, bytes]) -> str:
    """The form a version deploys: recorded (format 2), else the one its files hold."""
    recorded = meta.get("deploy_form")
    if isinstance(recorded, str) and recorded in _FORM_FILES:
        return recorded
    return "onnx" if ONNX in files else "torchscript"
