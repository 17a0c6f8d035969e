"""street2sat: localize street images against a tiled map of generated
satellite views (METHOD.md §5), with the thesis method and an improved one.

Start at ``localize.py`` (the orchestrator). The modules, by concern:
``tilemap.py`` the tile map format, ``build.py`` building one,
``frames.py`` street frames and the models' outputs (``models.py``,
``landmarks.py``), ``views.py`` the generated view's geometry; the matchers
``thesis.py``, ``generated_view.py`` (over ``composite.py``, the generated
map, and ``index.py``, the shortlist index) and ``ground_candidates.py``
(over ``ground.py``, the ground map, and ``ground_search.py``);
``candidates.py`` candidates and refinement, ``smoothing.py`` Viterbi and
interpolation, ``report.py`` evaluation, report and output layer."""
