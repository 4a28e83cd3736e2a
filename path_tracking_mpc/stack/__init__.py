"""The process stack: one scenario launched as separate node processes over DDS
(``launcher``), and the child processes, DDS domains and scheduling under it
(``processes``).
"""
