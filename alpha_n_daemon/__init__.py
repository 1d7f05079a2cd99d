"""Alpha-N: on-board daemon of an autonomous delivery robot (Raspberry Pi).

See README.md for the architecture; ../shared/reference/alpha-n-paper.md for the paper.
"""

__version__ = "0.1.0"
