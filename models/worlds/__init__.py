"""The worlds of the paper's experiments, apart from the generic BIRL core.

* :mod:`models.worlds.gridworld` -- N x N gridworlds and Boltzmann demonstrations;
* :mod:`models.worlds.light_box` -- the light box of Meltzoff (1988) and Gergely et
  al. (2002): a teacher's and a learner's world model (Fig. 2);
* :mod:`models.worlds.recycling` -- the recycling game of Section 3.2 (Table 1, Fig. 5).
"""
