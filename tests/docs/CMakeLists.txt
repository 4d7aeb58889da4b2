# Every figure docs/FIGURES.md lists is still in its doc, and the results
# file, key, table column or code it cites still holds it
# (tests/docs/test_figures.py). Needs /usr/bin/python3 with pytest and
# gcvla_sim (from sim/, no build); about 2 s.
add_test(NAME docs_figures
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
          ${CMAKE_CURRENT_SOURCE_DIR}/test_figures.py)
set_tests_properties(docs_figures PROPERTIES
  LABELS "docs"
  TIMEOUT 60
  ENVIRONMENT "PYTHONPATH=${CMAKE_SOURCE_DIR}/sim;PYTHONDONTWRITEBYTECODE=1")
