"""Writing values into a user's rig profile, keeping its comments and layout (tomlkit).

``rig calibrate`` and ``rig identify`` end by changing a few keys of the rig profile the user
ran with. :class:`ProfileEdit` reads the file once, collects the changes, shows them as a
unified diff, and writes them back only if

- the file is not one of the shipped profiles (those are the package's; ``rig init`` makes an
  editable copy),
- the file has not changed on disk since it was read (another editor, another run),
- the result still validates as a rig profile (a calibration never leaves a profile that the
  next run refuses),

and then atomically (a temporary file in the same folder, renamed over the old one), so that
a crash mid-write leaves the old profile. Every refusal is one :class:`~rig.errors.ConfigError`
line (exit code 2) with nothing written.

Example::

    edit = ProfileEdit.open(path)
    edit.set("encoder", "angle_offset_rad", 0.0123, comment="rig calibrate encoder, 2026-12-17")
    print(edit.diff())
    edit.write()
"""

from __future__ import annotations

import difflib
import hashlib
import math
import os
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomlkit
from tomlkit.items import Table
from tomlkit.toml_document import TOMLDocument

from rig.config.finding import PROFILES_DIR
from rig.errors import ConfigError

__all__ = ["ProfileEdit"]


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass
class ProfileEdit:
    """Pending changes to one TOML profile file.

    Attributes:
        path: The profile file.
        doc: The parsed document (tomlkit keeps comments, order and formatting).
        changes: ``(dotted key, old value, new value)`` of every :meth:`set`, in order.
    """

    path: Path
    doc: TOMLDocument
    _original: str
    _digest: str
    changes: list[tuple[str, Any, Any]] = field(default_factory=list)

    @classmethod
    def open(cls, path: Path) -> ProfileEdit:
        """Read ``path`` for editing; a missing, unreadable or shipped file is one line."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as e:
            raise ConfigError(f"{path}: cannot read the profile to edit it: {e.strerror}") from e
        if _is_shipped(path):
            raise ConfigError(
                f"{path}: a shipped profile is not edited; make your own copy with `rig init` "
                "and pass it with --rig")
        try:
            text = data.decode("utf-8")
            doc = tomlkit.parse(text)
        except (UnicodeDecodeError, tomlkit.exceptions.ParseError) as e:
            raise ConfigError(f"{path}: not a TOML file that can be edited: {e}") from e
        return cls(path=path, doc=doc, _original=text, _digest=_digest(data))

    def get(self, section: str, key: str) -> Any:
        """The current (possibly already changed) value of ``[section] key``, or None."""
        table = self._table(section, create=False)
        if table is None or key not in table:
            return None
        value = table[key]
        return value.unwrap() if hasattr(value, "unwrap") else value

    def set(self, section: str, key: str, value: Any, *, comment: str | None = None) -> None:
        """Set ``[section] key = value`` (a dotted section for a nested table).

        A missing table is appended at the end of the file (a comment line above it when
        ``comment`` is given); a key that exists keeps its place and its comment, unless
        ``comment`` replaces it. A float is written with 6 significant digits at least, as
        many as ``repr`` needs at most (a profile stays readable).
        """
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{self.path}: [{section}] {key} = {value!r}: not a finite number; "
                              "nothing written")
        table = self._table(section, create=True, comment=comment)
        assert table is not None
        old = self.get(section, key)
        item = tomlkit.item(_tidy(value))
        if comment is not None:
            item.comment(comment)
        elif key in table:
            trivia = table[key].trivia if hasattr(table[key], "trivia") else None
            if trivia is not None and trivia.comment:
                item.trivia.comment = trivia.comment
                item.trivia.comment_ws = trivia.comment_ws
        table[key] = item
        self.changes.append((f"{section}.{key}", old, _tidy(value)))

    def text(self) -> str:
        """The file's new text."""
        return tomlkit.dumps(self.doc)

    def diff(self) -> str:
        """The change as a unified diff (empty when nothing changed)."""
        return "".join(difflib.unified_diff(
            self._original.splitlines(keepends=True), self.text().splitlines(keepends=True),
            fromfile=f"{self.path} (now)", tofile=f"{self.path} (new)"))

    def write(self, *, validate: bool = True) -> None:
        """Write the changes atomically.

        Refused (one line, nothing written) if the file changed on disk since it was read,
        cannot be written, or would no longer load as a rig profile.
        """
        new = self.text()
        try:
            now = self.path.read_bytes()
        except OSError as e:
            raise ConfigError(f"{self.path}: cannot read the profile again before writing it: "
                              f"{e.strerror}; nothing written") from e
        if _digest(now) != self._digest:
            raise ConfigError(f"{self.path}: the file changed on disk since it was read; "
                              "nothing written (run the command again)")
        if validate:
            self._validate(new)
        self.check_writable()
        folder = self.path.parent
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
                f.write(new)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, self.path.stat().st_mode & 0o7777)
            os.replace(tmp, self.path)
        except OSError as e:
            Path(tmp).unlink(missing_ok=True)
            raise ConfigError(f"{self.path}: the profile cannot be written: {e.strerror}; "
                              "nothing written") from e
        self._original = new
        self._digest = _digest(new.encode("utf-8"))

    def check_writable(self) -> None:
        """Refuse now if the file or its folder cannot be written (before a calibration moves).

        Raises:
            ConfigError: One line, nothing written.
        """
        folder = self.path.parent
        if not os.access(folder, os.W_OK) or (self.path.exists()
                                              and not os.access(self.path, os.W_OK)):
            raise ConfigError(f"{self.path}: the profile cannot be written (read-only); "
                              "nothing written")

    # ----------------------------------------------------------------------------- helpers

    def _table(self, section: str, *, create: bool, comment: str | None = None) -> Table | None:
        node: Any = self.doc
        parts = section.split(".")
        for i, part in enumerate(parts):
            if part not in node:
                if not create:
                    return None
                new = tomlkit.table()
                if i == len(parts) - 1 and comment is not None and node is self.doc:
                    node.add(tomlkit.nl())
                    node.add(tomlkit.comment(comment))
                node[part] = new
            node = node[part]
            if not isinstance(node, (Table, dict)):
                raise ConfigError(f"{self.path}: [{'.'.join(parts[:i + 1])}] is not a table; "
                                  "nothing written")
        return node if isinstance(node, Table) else None

    def _validate(self, new: str) -> None:
        from rig.config.loading import validate  # imported late: no import cycle
        from rig.config.rig import RigProfile

        data = tomllib.loads(new)
        data.setdefault("name", self.path.stem.removeprefix("rig-")[:64] or "rig")
        try:
            validate(RigProfile, data, str(self.path))
        except ConfigError as e:
            raise ConfigError(f"{e} (after the change); nothing written") from e


def _tidy(value: Any) -> Any:
    """A float rounded to what is worth writing (12 significant digits); others unchanged."""
    if isinstance(value, float):
        return float(f"{value:.12g}")
    return value


def _is_shipped(path: Path) -> bool:
    try:
        return path.resolve().parent == PROFILES_DIR.resolve()
    except OSError:
        return False
