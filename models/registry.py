"""The model registry: a directory of immutable, integrity-checked versions per component.

Layout (root from ``--registry``, else ``$PEGVS_REGISTRY``, else
``$XDG_DATA_HOME/pegvs/registry``, i.e. ``~/.local/share/pegvs/registry``)::

    index.json               components -> versions (with each manifest's sha256) and aliases
    events.jsonl             append-only log of publishes and promotions (forced ones marked)
    .lock                    fcntl lock taken by every change of the index
    LED/1/                   one version, never changed after its publish:
        weights.pt           state_dict + model config (rebuilds the eager model)
        model.torchscript.pt frozen TorchScript deployment form (needs no zoo code)
        metadata.json        component, version, arch, preprocessing, geometry, card, gate, ...
        metrics.json  training.json  dataset.json  MODEL_CARD.md
        manifest.json        sha256 and size of every file above (written last)

References: ``LED`` (= ``LED@deployed``, what a cell should run), ``LED@ALIAS``,
``LED@latest`` (the newest version), ``LED/3``.

A publish writes the version in a staging directory, then — holding the lock —
takes the next free number, moves the directory into place with one
``rename`` and replaces the index atomically (temp file + ``os.replace``), so
processes publishing at once never lose a version or corrupt the index, and a
killed publish leaves no half version.  :meth:`Registry.load` checks the
manifest against the index and every file against the manifest, so a
tampered or truncated artifact is refused.
"""

from __future__ import annotations

import contextlib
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
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from models._modelcard import render_model_card
from models.errors import ExportError, GateError, IntegrityError, ModelRefError, RegistryError
from models.preprocess import Preprocessing
from vsdata.cards import load_card
from vsdata.errors import VsdataError

if TYPE_CHECKING:  # torch loads only where a model is built, loaded or exported
    from models.architectures import DeployModule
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
TORCHSCRIPT = "model.torchscript.pt"
METADATA = "metadata.json"
METRICS = "metrics.json"
TRAINING = "training.json"
DATASET = "dataset.json"
MODEL_CARD = "MODEL_CARD.md"
MANIFEST = "manifest.json"

DEPLOYED = "deployed"
LATEST = "latest"  # virtual alias: the newest version
FORMS = ("torchscript", "eager")

_COMPONENT = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"
_ALIAS = r"[a-z][a-z0-9_-]{0,31}"
_REF = re.compile(rf"^(?P<component>{_COMPONENT})(?:/(?P<version>[0-9]+)|@(?P<alias>{_ALIAS}))?$")
REF_HELP = "COMPONENT, COMPONENT@ALIAS or COMPONENT/VERSION (e.g. LED, LED@deployed, LED/3)"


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


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class Registry:
    """A registry directory; see the module docstring for the layout and the guarantees."""

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = Path(root) if root is not None else default_root()

    def __repr__(self) -> str:
        return f"Registry({str(self.root)!r})"

    # --- index and lock ---------------------------------------------------------
    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.root / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise RegistryError(f"{self.root}: cannot open the registry: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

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
        _write_atomic(self.root / INDEX, _json_bytes(index))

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

    def load(self, ref: str | ModelRef, form: str = "torchscript") -> Regressor:
        """The deployable regressor of ``ref``, after checking the sha256 of every file.

        ``form="torchscript"`` runs the exported form (no zoo code involved);
        ``"eager"`` rebuilds the network from ``weights.pt``.
        """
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
        preprocessing = Preprocessing.from_dict(meta["preprocessing"])
        import torch

        from models.export import load_torchscript
        from models.regressor import Regressor

        module: torch.nn.Module
        if form == "torchscript":
            try:
                module = load_torchscript(files[TORCHSCRIPT])
            except ExportError as exc:
                raise IntegrityError(f"{component}/{version}: {exc}") from None
        else:
            module = self._eager(files[WEIGHTS], f"{component}/{version}")
        return Regressor(module, preprocessing, meta)

    @staticmethod
    def _eager(weights: bytes, ref: str) -> DeployModule:
        import torch

        from models.architectures import DeployModule, model_from_config

        try:
            payload = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
            net = model_from_config(payload["model_config"])
            net.load_state_dict(payload["state_dict"])
        except Exception as exc:
            raise IntegrityError(f"{ref}: {WEIGHTS} does not load: {exc}") from None
        return DeployModule(net).eval()

    def list_versions(self) -> list[dict[str, Any]]:
        """One row per version: component, version, arch, val error, gate, aliases, created."""
        self._require()
        index = self._read_index()
        rows = []
        for component in sorted(index["components"]):
            entry = index["components"][component]
            aliases = entry.get("aliases", {})
            for v in sorted(entry["versions"], key=int):
                info = entry["versions"][v]
                rows.append(
                    {
                        "component": component,
                        "version": int(v),
                        "ref": f"{component}/{v}",
                        "arch": info.get("arch"),
                        "val_rmse_mm": info.get("val_rmse_mm"),
                        "gate_threshold_mm": info.get("gate_threshold_mm"),
                        "passes_gate": info.get("passes_gate"),
                        "aliases": sorted(
                            a for a, rec in aliases.items() if rec["version"] == int(v)
                        ),
                        "created": info.get("created"),
                    }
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
    def publish(self, result: TrainResult, *, alias: str | None = "candidate") -> dict[str, Any]:
        """Store ``result`` as the component's next version; point ``alias`` at it (None: none).

        The ``deployed`` alias is never set here: that goes through the gate in
        :meth:`promote`.  Returns the version's row (as :meth:`list` gives it).
        """
        if alias is not None:
            self.check_alias(alias)
            if alias == DEPLOYED:
                raise GateError("publish cannot set 'deployed'; use promote (it applies the gate)")
        component = result.component
        if not re.fullmatch(_COMPONENT, component):
            raise RegistryError(
                f"component name {component!r} cannot be stored (letters, digits, _.-)"
            )
        deploy = result.deploy_module()
        import torch

        from models.export import torchscript_bytes
        from models.regressor import geometry_record

        ts = torchscript_bytes(deploy)
        _check_export(deploy, ts, result.preprocessing)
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
            TORCHSCRIPT: ts,
            METRICS: _json_bytes(metrics),
            TRAINING: _json_bytes(training),
            DATASET: _json_bytes(dataset),
        }
        info = result.info
        meta_base = {
            "format": "pegvs-model",
            "format_version": 1,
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
            "forms": {"torchscript": TORCHSCRIPT, "weights": WEIGHTS},
            "torch_version": torch.__version__,
        }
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
                    MODEL_CARD: render_model_card(meta).encode(),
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
                "arch": meta["arch"],
                "val_rmse_mm": metrics.get("val_rmse_mm"),
                "gate_threshold_mm": metrics.get("gate_threshold_mm"),
                "passes_gate": metrics.get("passes_gate"),
            }
            if alias is not None:
                entry["aliases"][alias] = {
                    "version": version,
                    "set_at": meta["created"],
                    "forced": False,
                }
            self._write_index(index)
            self._log({"event": "publish", "ref": f"{component}/{version}", "alias": alias})
        return next(r for r in self.list_versions() if r["ref"] == f"{component}/{version}")

    def _next_version(self, component: str, entry: dict[str, Any]) -> int:
        """One past every version in the index and on disk (skips an interrupted publish too)."""
        taken = {int(v) for v in entry["versions"]}
        folder = self.root / component
        if folder.is_dir():
            taken |= {int(p.name) for p in folder.iterdir() if p.name.isdigit()}
        return max(taken, default=0) + 1

    # --- aliases and the gate --------------------------------------------------------------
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

    def gate(self, ref: str | ModelRef) -> dict[str, Any]:
        """The deploy-gate decision for a version: its val error against the card's threshold.

        The threshold comes from the card the model was trained with, re-read
        now (so a tightened gate applies), else the card of that name, else the
        threshold recorded at training.
        """
        meta = self.metadata(ref)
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
        value = meta["metrics"].get("val_rmse_mm")
        passed = isinstance(value, int | float) and value < threshold_m * 1e3
        return {
            "ref": f"{meta['component']}/{meta['version']}",
            "val_rmse_mm": value,
            "threshold_mm": threshold_m * 1e3,
            "threshold_source": source,
            "passed": bool(passed),
        }

    def promote(
        self, ref: str | ModelRef, alias: str, *, force: bool = False, reason: str | None = None
    ) -> dict[str, Any]:
        """Point ``alias`` at the version ``ref`` names; ``deployed`` must pass the gate (or force).

        A forced promotion is recorded in the alias record and the event log.
        """
        self.check_alias(alias)
        component, version = self.resolve(ref)
        decision = self.gate(f"{component}/{version}") if alias == DEPLOYED else None
        if decision is not None and not decision["passed"] and not force:
            value = decision["val_rmse_mm"]
            shown = f"{value:.4f} mm" if isinstance(value, int | float) else "unknown"
            raise GateError(
                f"{component}/{version} fails the deploy gate: val in-plane error {shown} is not "
                f"below {decision['threshold_mm']:.4f} mm ({decision['threshold_source']}); "
                "collect more data and retrain, or use --force"
            )
        with self._locked():
            index = self._read_index()
            entry = index["components"][component]
            if str(version) not in entry["versions"]:
                raise ModelRefError(f"{component} has no version {version}")
            previous = entry.get("aliases", {}).get(alias, {}).get("version")
            forced = bool(force and decision is not None and not decision["passed"])
            record: dict[str, Any] = {
                "version": version,
                "set_at": _now(),
                "forced": forced,
                "previous": previous,
            }
            if decision is not None:
                record["gate"] = decision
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
        return {"component": component, "alias": alias, "ref": f"{component}/{version}", **record}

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
        """Write the version's deployment form as ``torchscript`` or ``onnx`` to ``out``."""
        from models.export import FORMATS, onnx_bytes, write_export

        if fmt not in FORMATS:
            raise ExportError(f"unknown export format {fmt!r} (known: {', '.join(FORMATS)})")
        self._require()
        index = self._read_index()
        component, version = self._resolve(index, ref)
        entry = index["components"][component]
        files = self._read_files(component, version, entry["versions"][str(version)])
        if fmt == "torchscript":
            data = files[TORCHSCRIPT]
        else:
            meta = json.loads(files[METADATA])
            pre = Preprocessing.from_dict(meta["preprocessing"])
            module = self._eager(files[WEIGHTS], f"{component}/{version}")
            data = onnx_bytes(module, pre.n_cameras, pre.resolution)
        return write_export(data, out)


def _check_export(module: DeployModule, ts: bytes, pre: Preprocessing) -> None:
    """Refuse to publish a TorchScript form that does not reproduce the eager model."""
    import torch

    from models.export import load_torchscript

    gen = torch.Generator().manual_seed(0)
    crops = torch.randint(
        0, 256, (2, pre.n_cameras, pre.resolution, pre.resolution, 3), generator=gen
    )
    crops = crops.to(torch.uint8)
    with torch.inference_mode():
        expected = module(crops)
        got = load_torchscript(ts)(crops)
    if not torch.allclose(expected, got, atol=1e-5, rtol=1e-4):
        err = float((expected - got).abs().max())
        raise ExportError(f"the TorchScript form differs from the eager model by {err:.3g}")
