"""street2sat: localize street images against a tiled map of generated
satellite views (METHOD.md §5), with the thesis method and an improved one."""
