"""Baselines on a tabular MDP: ME-IRL (Ziebart et al. 2008) and LPAL (Syed, Bowling & Schapire
2008) in `irl`; the domains run them (four rooms: `stages.domains.four_rooms.baselines`)."""
