"""Entry point for ``python -m fourierpc``."""

from fourierpc.cli.main import main

if __name__ == "__main__":  # pragma: no cover
    main()
