"""The PDA map's own experiments: ``pda_obstacles`` (``obstacles``: planning around walls, SPEC §3.7)
and ``pda_bioreactor`` (``bioreactor``: control through the map itself), and the world both run in
(``world``: start/target pairs, babbling, batched planning episodes, their summaries and figures)."""
