% movers.pl with two movers a cell (32 declared input atoms) and a label over pairs of movers
% anywhere on the grid (two movers ending in one cell). As written, ProbLog's constraint for the
% annotated disjunctions makes its circuit exceed the 30 s compile bound; per label group with
% the disjunctions as independent coins it compiles (benchmarks/test_unseen_packs.py).
cell(X,Y) :- between(0,3,X), between(0,3,Y).
dio_input(mover(X,Y,K)) :- cell(X,Y), between(1,2,K).
dio_key(agent/2).
dio_key(action/1).
:- dio_include('movers_rules.pl').
dio_label(jam, -1).
jam :- mover(X,Y,K), next_at(X,Y,K,NX,NY), mover(X2,Y2,K2), next_at(X2,Y2,K2,NX,NY), (X,Y,K) @< (X2,Y2,K2).
