"""The plugin's config files, on sdsnet's search path after sdsnet's own (``sdsnet.plugins``)."""
