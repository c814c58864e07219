"""The numeric heart of fieldcal: numpy, scipy and the standard library only.

Lengths in mm, angles in rad. Every function takes arrays and returns result objects;
nothing here prints, reads files or knows about the command line.
"""
