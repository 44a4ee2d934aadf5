"""Held-out mazes for the planners (drawn for the tests, never used to tune a setting): long detours,
narrow doors and dead ends. Rows top to bottom, '1' wall, '0' free; every free cell reaches every other."""

HELD_OUT = {
    # a spiral: the centre reaches the outside only by walking every ring
    "spiral": ["000000000", "011111110", "010000010", "010111010", "010101010", "010001010", "011111010",
               "000000010", "111111110"],
    # a U-shaped detour: the rows above and below the middle wall join only at its far ends
    "u_detour": ["000000000", "011111110", "000000010", "111111010", "000000010", "011111110", "000000000"],
    # three rooms in a row, joined by one-cell doors
    "three_rooms": ["000010000100000", "000010000100000", "000000000000000", "000010000100000", "000010000100000"],
    # a comb: one-cell dead-end corridors off a spine; tooth to tooth is up, across and down
    "comb": ["0000000000000", "0101010101010", "0101010101010", "0101010101010", "0101010101010"],
    # two halls, one narrow door at the far end of the wall between them
    "far_door": ["00000000000", "00000000000", "11111111101", "00000000000", "00000000000"],
}
