"""Shared-control MPC, installed as ``psychic.control`` (see DESIGN §1 and §4)."""

if __name__ != "psychic.control":  # pragma: no cover - exercised by a subprocess test
    raise ImportError(
        f"this directory is the package 'psychic.control' and cannot be imported as {__name__!r}; "
        "install the project (pip install -e .) and use 'import psychic.control'. A top-level "
        "'control' would also shadow python-control."
    )
