"""Evaluate a policy beside the classical controller and draw the paper's figures.

    python eval.py                          # shipped policy vs controller, 1000 episodes, n = 5..9
    python eval.py --policy controller      # the controller alone
    python eval.py --policy runs/fast-seed0 --episodes 200 --agents 6,8,9 --domains heldout
    python eval.py --json results.json --domains my_polygons.json

See ``python eval.py --help``.
"""

from jaxcover.evalcli import main

if __name__ == "__main__":
    main()
