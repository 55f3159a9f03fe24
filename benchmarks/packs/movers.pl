% An unseen pack of the kind issue 49 names (benchmarks/test_unseen_packs.py): several
% independently moving obstacles on a 4x4 grid in absolute coordinates, 64 declared input atoms,
% the agent's cell and action as the key, one label defined through negation.
cell(X,Y) :- between(0,3,X), between(0,3,Y).
dio_input(mover(X,Y,K)) :- cell(X,Y), between(1,4,K).
dio_key(agent/2).
dio_key(action/1).
:- dio_include('movers_rules.pl').
