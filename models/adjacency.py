"""The two ways TA-BoW counts temporal adjacency (DESIGN.md §4.6).

``"run"``: every frame of a run of one codeword counts the codewords before and after the run;
``"transition"``: each run boundary counts once.  The batch encoder, the live window and the model
bundle's loader all check against this one list; it imports nothing, so the live engine can.
"""

ADJACENCIES = ("run", "transition")
