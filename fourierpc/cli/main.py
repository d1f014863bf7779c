"""The ``fourierpc`` command line.

``fourierpc fit|validate|test|predict`` is a LightningCLI in subclass mode for model and data, so any
encoder, feature map or datamodule is chosen by ``class_path`` in YAML (short class names resolve because
this module imports the subpackages). The project's own verbs (``configs``, ``demos``, ``rollout``, ...)
live in [`COMMANDS`][fourierpc.cli.main.COMMANDS]: adding one is one entry there plus one function that takes
the remaining ``argv``.

``--config NAME.yaml`` that is not an existing file resolves against the configs shipped in
``fourierpc/configs/``; ``fourierpc fit`` with no config runs the built-in precision task
(``precision.yaml``).
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from fourierpc._names import COMPONENT_MODULES, import_components
from fourierpc.cli.trainer_setup import quiet_notices

__all__ = [
    "COMMANDS",
    "DEFAULT_CONFIG",
    "LIGHTNING_VERBS",
    "Command",
    "ConfigError",
    "FourierCLI",
    "check_lightning_argv",
    "config_chain",
    "config_dir",
    "configs_main",
    "list_configs",
    "main",
    "resolve_config",
    "resolve_fragment",
]

LIGHTNING_VERBS = ("fit", "validate", "test", "predict")
"""The LightningCLI subcommands."""

DEFAULT_CONFIG = "precision.yaml"


@dataclass(frozen=True)
class Command:
    """A project verb of the ``fourierpc`` CLI.

    Attributes:
        target: ``"module:function"``; the function takes the remaining argv (``list[str]``) and returns
            an exit code or ``None``. Imported only when the verb runs, so ``fourierpc --help`` stays fast.
        help: One line shown by ``fourierpc --help``.
    """

    target: str
    help: str

    def load(self) -> Callable[[list[str]], int | None]:
        """Import and return the verb's function."""
        module, _, func = self.target.partition(":")
        return getattr(importlib.import_module(module), func)


COMMANDS: dict[str, Command] = {
    "configs": Command("fourierpc.cli.main:configs_main", "List the configs shipped with fourierpc."),
    "rollout": Command("fourierpc.cli.rollout:rollout_main", "Evaluate a checkpoint in simulation (JSON results)."),
    "demos": Command("fourierpc.cli.demos:demos_main", "Generate demonstrations into the episode cache."),
    "data": Command(
        "fourierpc.cli.data:data_main", "Inspect, view, check and convert datasets (info|show|check|convert)."
    ),
    "spectrum": Command(
        "fourierpc.cli.analysis:spectrum_main", "Graph-Fourier spectrum of a policy's saliency (JSON + HTML)."
    ),
    "report": Command(
        "fourierpc.cli.analysis:report_main", "Bootstrap IQM table and bar chart from rollout JSON files."
    ),
}
"""Project verbs by name. Issues that add a verb add one line here."""


def config_dir() -> Path:
    """Folder of the configs shipped inside the package."""
    return Path(__file__).resolve().parent.parent / "configs"


def list_configs() -> dict[str, str]:
    """Shipped configs and their one-line descriptions (the first ``#`` comment line of each file).

    Returns:
        Mapping from file name (e.g. ``"precision.yaml"``) to description.
    """
    out: dict[str, str] = {}
    for path in sorted(config_dir().rglob("*.yaml")):
        desc = ""
        for line in path.read_text().splitlines():
            if line.startswith("#"):
                desc = line.lstrip("#").strip()
                break
        out[str(path.relative_to(config_dir()))] = desc
    return out


def resolve_config(name: str) -> str:
    """Resolve a ``--config`` value.

    An existing path is returned unchanged; otherwise the name is looked up in the shipped configs (with
    or without the ``.yaml`` suffix).

    Args:
        name: The value given to ``--config``.

    Returns:
        A path that exists.

    Raises:
        FileNotFoundError: If neither the path nor a shipped config of that name exists.
    """
    if os.path.exists(name) or name.startswith(("{", "[")) or "\n" in name:
        return name
    for candidate in (name, name + ".yaml"):
        path = config_dir() / candidate
        if path.is_file():
            return str(path)
    shipped = ", ".join(list_configs()) or "none"
    raise FileNotFoundError(f"config {name!r} is neither a file nor a shipped config (shipped: {shipped})")


def config_chain(name: str) -> list[str]:
    """A config and the configs it extends, base first.

    A shipped config may start with a line ``# extends: OTHER.yaml``; ``fourierpc`` then passes
    ``--config OTHER.yaml`` before it, so the file holds only what differs (e.g. ``precision_noff.yaml``
    swaps the feature map of ``precision.yaml``).

    Args:
        name: A ``--config`` value (path or shipped name).

    Returns:
        Resolved paths, the most basic first and ``name`` last.

    Raises:
        FileNotFoundError: If a config in the chain does not exist.
        ValueError: If the chain loops.
    """
    chain: list[str] = []
    current: str | None = resolve_config(name)
    while current is not None:
        if current in chain:
            raise ValueError(f"config {current!r} extends itself (chain: {' -> '.join(chain)})")
        chain.append(current)
        parent = None
        if os.path.isfile(current):
            with open(current) as fh:
                for line in fh:
                    if not line.startswith("#"):
                        break
                    if line.lstrip("# ").startswith("extends:"):
                        parent = resolve_config(line.split(":", 1)[1].strip())
                        break
        current = parent
    return chain[::-1]


def resolve_fragment(value: str) -> str:
    """Resolve an encoder value (``--model.init_args.encoder encoders/point_patch.yaml``) like ``--config``.

    An existing path, inline YAML/JSON or a class name is returned unchanged; otherwise a shipped config
    fragment of that name (``encoders/point_patch.yaml``, also ``point_patch.yaml`` or ``point_patch``, found
    in ``fourierpc/configs/encoders/``) gives its path.

    Args:
        value: The value given on the command line.

    Returns:
        The path of the shipped fragment, or ``value`` unchanged.

    Example:
        >>> resolve_fragment("encoders/point_patch.yaml").endswith("configs/encoders/point_patch.yaml")
        True
        >>> resolve_fragment("PointPatch")
        'PointPatch'
    """
    if os.path.exists(value) or value.startswith(("{", "[")) or "\n" in value:
        return value
    for folder in (config_dir(), config_dir() / "encoders"):
        for candidate in (value, value + ".yaml"):
            path = folder / candidate
            if path.is_file() and path.suffix == ".yaml":
                return str(path)
    return value


def _is_encoder_key(key: str) -> bool:
    """``--model.init_args.encoder``, ``--model.encoder``, ``--model.init_args.goal_encoder`` ..."""
    return key.startswith("--model.") and key.rsplit(".", 1)[-1].endswith("encoder")


def _rewrite_lightning_argv(argv: list[str], add_default: bool = True) -> list[str]:
    """Resolve ``--config`` values (with their ``extends`` chains) and add the default config to a bare ``fit``."""
    out: list[str] = []
    has_config = False
    i = 0
    while i < len(argv):
        arg = argv[i]
        value = None
        if arg in ("--config", "-c") and i + 1 < len(argv):
            value = argv[i + 1]
            i += 2
        elif arg.startswith("--config="):
            value = arg.split("=", 1)[1]
            i += 1
        else:
            key, eq, given = arg.partition("=")
            if _is_encoder_key(key) and eq:
                out.append(f"{key}={resolve_fragment(given)}")
            elif _is_encoder_key(key) and i + 1 < len(argv):
                out += [arg, resolve_fragment(argv[i + 1])]
                i += 1
            else:
                out.append(arg)
            i += 1
            continue
        has_config = True
        for path in config_chain(value):
            out += ["--config", path]
    wants_help = any(a in ("-h", "--help") for a in out)
    if add_default and not has_config and not wants_help and out and out[0] == "fit":
        out = [out[0], *[x for p in config_chain(DEFAULT_CONFIG) for x in ("--config", p)], *out[1:]]
    return out


class ConfigError(ValueError):
    """A ``--config`` file or command-line value that cannot be used (printed as one line, exit code 2)."""


def _short_class_names() -> list[str]:
    names = []
    for mod in COMPONENT_MODULES:
        module = importlib.import_module(mod)
        names += [n for n in getattr(module, "__all__", []) if isinstance(getattr(module, n, None), type)]
    return sorted(set(names))


def check_lightning_argv(argv: Sequence[str]) -> None:
    """Check what LightningCLI would report unclearly: YAML syntax of ``--config`` files, short class names.

    Args:
        argv: The rewritten LightningCLI argv (``--config`` values are paths).

    Raises:
        ConfigError: Naming the file, line and column of a YAML syntax error, or the argument holding an
            unknown short ``class_path`` (with the closest known names).
    """
    import difflib

    import yaml

    i = 0
    args = list(argv)
    while i < len(args):
        arg = args[i]
        if arg == "--config" and i + 1 < len(args) and os.path.isfile(args[i + 1]):
            path = args[i + 1]
            try:
                yaml.safe_load(Path(path).read_text(encoding="utf-8"))
            except yaml.YAMLError as err:
                mark = getattr(err, "problem_mark", None)
                where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
                problem = getattr(err, "problem", None) or str(err).splitlines()[0]
                raise ConfigError(f"{path}: YAML syntax error at {where}: {problem}") from None
            i += 2
            continue
        key, value = None, None
        if arg.startswith("--") and arg.split("=", 1)[0].endswith(".class_path"):
            if "=" in arg:
                key, value = arg.split("=", 1)
            elif i + 1 < len(args):
                key, value = arg, args[i + 1]
        if key and value and "." not in value and not value.startswith(("{", "[")):
            known = _short_class_names()
            if value not in known:
                close = difflib.get_close_matches(value, known, n=3, cutoff=0.5)
                hint = f"; did you mean {', '.join(close)}?" if close else ""
                raise ConfigError(
                    f"{key}: unknown class {value!r}{hint} (short names resolve in {', '.join(COMPONENT_MODULES)}; "
                    "otherwise give a full import path)"
                )
        i += 1


def _cli_class() -> type:
    from lightning.pytorch.cli import LightningCLI

    from fourierpc.cli.trainer_setup import TrainerSetup

    class _FourierCLI(TrainerSetup, LightningCLI):
        """LightningCLI with fourierpc's argument links between data and model."""

        def add_arguments_to_parser(self, parser) -> None:  # noqa: ANN001
            """Link what the data defines (action and proprio sizes, horizon) into the model."""
            for key in ("horizon", "history", "memory_frame"):
                parser.link_arguments(f"data.init_args.{key}", f"model.init_args.{key}", apply_on="parse")
            for key in ("action_dim", "proprio_dim", "target_dim"):
                parser.link_arguments(f"data.{key}", f"model.init_args.{key}", apply_on="instantiate")

        def _data_config(self) -> object:
            data = self._get(self.config, "data")
            return data.as_dict() if hasattr(data, "as_dict") else data

        def instantiate_trainer(self, **kwargs: object) -> object:
            """The trainer, writing checkpoints atomically and recording the datamodule's config in them."""
            from fourierpc.cli.resume import install

            trainer = super().instantiate_trainer(**kwargs)
            self._run_record = install(trainer, self._data_config())
            return trainer

        def _parse_ckpt_path(self) -> None:
            """Check a ``--ckpt_path`` file first; ``fit`` compares its settings instead of adopting them.

            Lightning's own step loads the file unchecked (a raw traceback for a text, torn or pickled file)
            and, for every verb, makes the checkpoint's model the config's; a fit would then silently train
            another model than the one its config names ([`prepare_fit`][fourierpc.cli.resume.prepare_fit]
            refuses that, naming the differing settings).
            """
            from fourierpc.cli.resume import check_ckpt_path

            subcommand = self.config.get("subcommand")
            if subcommand:
                check_ckpt_path(self.config[subcommand].get("ckpt_path"))
            if subcommand != "fit":
                super()._parse_ckpt_path()

        def before_fit(self) -> None:
            """Choose the checkpoint to resume from, or refuse a fit that would change or lose a run."""
            from fourierpc.cli.resume import prepare_fit

            config = self.config_init["fit"]
            config["ckpt_path"] = prepare_fit(
                self.trainer, self.model, self._data_config(), config.get("ckpt_path"), self._run_record
            )

    return _FourierCLI


def FourierCLI(args: Sequence[str] | None = None, run: bool = True, **kwargs: object) -> object:  # noqa: N802
    """Build fourierpc's LightningCLI (what ``fourierpc fit`` runs).

    Args:
        args: Arguments after the program name (e.g. ``["fit", "--config", "precision.yaml"]``);
            ``--config`` names resolve against the shipped configs.
        run: Run the subcommand (``False`` only instantiates, for notebooks and tests).
        **kwargs: Extra keyword arguments for ``LightningCLI``.

    Returns:
        The ``LightningCLI`` instance (its ``.model``, ``.datamodule`` and ``.trainer`` are set).
    """
    import_components()
    from fourierpc.data import BaseDataModule
    from fourierpc.policy import DiffusionPolicy

    cls = _cli_class()
    argv = list(args) if args is not None else sys.argv[1:]
    if run:
        argv = _rewrite_lightning_argv(argv)
    else:
        argv = _rewrite_lightning_argv(["fit", *argv], add_default=False)[1:]
    check_lightning_argv(argv)
    options = dict(
        model_class=DiffusionPolicy,
        datamodule_class=BaseDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        # omegaconf+: interpolations resolve after every config and override is merged, so the shipped
        # configs' `${....default_root_dir}/checkpoints` follows `--trainer.default_root_dir`.
        parser_kwargs={"parser_mode": "omegaconf+"},
        run=run,
        args=argv,
        auto_configure_optimizers=False,
    )
    if not run:
        # Built for notebooks and tests that call trainer.fit themselves: do not drop a config.yaml in cwd.
        options["save_config_callback"] = None
    options.update(kwargs)
    # fourierpc always passes its rewritten argv explicitly (resolved --config paths); Lightning's warning
    # about ``args`` next to a non-empty ``sys.argv`` does not apply.
    warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended to run")
    # With PreemptionCheckpoint configured, Lightning resumes every fit from "last" when one exists (and
    # says "Restoring states from the checkpoint path ..."); its two notices about that are noise on a
    # first run.
    warnings.filterwarnings("ignore", message=r"`\.fit\(ckpt_path=None\)` was called without a model")
    warnings.filterwarnings("ignore", message=r'\.fit\(ckpt_path="last"\) is set, but there is no last checkpoint')
    # A fit into a folder that holds checkpoints is a resume of that run (fourierpc.cli.resume refuses any other).
    warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
    return cls(**options)


def _print_help() -> None:
    from fourierpc import __version__

    lines = [
        f"fourierpc {__version__}: Fourier features for point-cloud imitation learning",
        "",
        "usage: fourierpc <command> [options]   (fourierpc <command> --help for its options)",
        "",
        "training (LightningCLI; --config NAME.yaml also finds the shipped configs):",
    ]
    verbs = {
        "fit": "Train a policy (no --config: the built-in precision task).",
        "validate": "Run validation on a checkpoint.",
        "test": "Run the test loop.",
        "predict": "Run prediction.",
    }
    width = max(len(n) for n in [*verbs, *COMMANDS]) + 2
    lines += [f"  {name:<{width}}{text}" for name, text in verbs.items()]
    lines += ["", "fourierpc commands:"]
    lines += [f"  {name:<{width}}{cmd.help}" for name, cmd in COMMANDS.items()]
    print("\n".join(lines))


def configs_main(argv: list[str]) -> int:
    """``fourierpc configs``: list the shipped configs with their descriptions.

    Args:
        argv: Remaining arguments (``--path`` prints only the folder, for ``$(fourierpc configs --path)``).

    Returns:
        Exit code 0.
    """
    if "--path" in argv:
        print(config_dir())
        return 0
    configs = list_configs()
    width = max((len(n) for n in configs), default=0) + 2
    for name, desc in configs.items():
        print(f"{name:<{width}}{desc}")
    return 0


def _data_errors() -> tuple[type[BaseException], ...]:
    """Errors that mean unusable input data or files: printed as one line (rc 1) instead of a traceback."""
    from fourierpc.data.store import CorruptCacheError
    from fourierpc.geometry.preprocess import EmptyCloudError

    return (CorruptCacheError, EmptyCloudError, ValueError, KeyError)


_WRAPPERS = ("Does not validate against any of the Union subtypes", "Problem with given class_path")


def _cause(err: BaseException) -> BaseException | str:
    """The innermost reason of a jsonargparse validation error (``batch_size must be >= 1, got -4``)."""
    seen = set()
    while str(err).strip().startswith(_WRAPPERS) and id(err) not in seen:
        seen.add(id(err))
        inner = err.__cause__ or err.__context__
        if inner is None:
            break
        err = inner
    text = str(err).strip()
    if text.startswith(_WRAPPERS):
        reasons = [line.strip()[2:] for line in text.splitlines() if line.strip().startswith("- ")]
        reasons = [r for r in reasons if not r.startswith("Expected a <class 'NoneType'>")]
        if reasons:
            return reasons[0]
    return err


def _one_line(err: BaseException) -> str:
    cause = _cause(err)
    if isinstance(cause, str):
        return cause
    err = cause
    text = str(err).strip()
    if isinstance(err, KeyError):
        text = text.strip("'\"")
    text = text or type(err).__name__
    lines = text.splitlines()
    return lines[0] if len(lines) == 1 else lines[0] + " (...)"


def main(argv: Sequence[str] | None = None) -> int | None:
    """Run the ``fourierpc`` command line.

    Args:
        argv: Arguments after the program name; ``sys.argv[1:]`` by default.

    Returns:
        The verb's exit code (``None`` for the LightningCLI verbs). Unusable data or files (a corrupt cache, an
        empty frame, a file that is no checkpoint) end with one ``error:`` line, exit 1 (traceback: FOURIERPC_DEBUG=1).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        _print_help()
        return 0
    if args[0] == "--version":
        from fourierpc import __version__

        print(__version__)
        return 0
    verb = args[0]
    debug = os.environ.get("FOURIERPC_DEBUG", "") not in ("", "0")
    quiet_notices()  # here and in the verbs' worker processes
    if verb in COMMANDS:
        try:
            code = COMMANDS[verb].load()(args[1:])
        except FileNotFoundError as err:
            print(f"fourierpc {verb}: error: {err}", file=sys.stderr)
            code = 2
        except _data_errors() as err:
            if debug:
                raise
            print(f"fourierpc {verb}: error: {_one_line(err)}", file=sys.stderr)
            code = 1
        if argv is None:
            sys.exit(code or 0)
        return code
    if verb in LIGHTNING_VERBS:
        from lightning.fabric.utilities.exceptions import MisconfigurationException

        from fourierpc.cli.resume import RunFolderError

        try:
            FourierCLI(args)
        except (FileNotFoundError, ConfigError, MisconfigurationException, RunFolderError) as err:
            print(f"fourierpc {verb}: error: {_one_line(err)}", file=sys.stderr)
            if argv is None:
                sys.exit(2)
            return 2
        except _data_errors() as err:
            if debug:
                raise
            code = 2 if str(err).strip().startswith(_WRAPPERS) else 1  # a value the command line gave
            print(f"fourierpc {verb}: error: {_one_line(err)}", file=sys.stderr)
            if argv is None:
                sys.exit(code)
            return code
        return None
    known = ", ".join([*LIGHTNING_VERBS, *COMMANDS])
    print(f"fourierpc: unknown command {verb!r} (known: {known}); see fourierpc --help", file=sys.stderr)
    if argv is None:
        sys.exit(2)
    return 2
