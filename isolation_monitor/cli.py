"""The isolation-monitor command."""
import sys


def main(argv=None) -> int:
    print("isolation-monitor: under construction")
    return 0


if __name__ == "__main__":
    sys.exit(main())
