"""sdsnet's Hydra search-path plugin (``searchpath.py``): the ``conf`` packages of installed sdsnet plugins."""
