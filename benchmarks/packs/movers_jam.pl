% movers.pl plus a label over pairs of movers anywhere on the grid (two movers ending in one
% cell): every input atom is relevant to every key. As written, the circuit over the 64 atoms
% exceeds the 30 s compile bound; its label alone, with the disjunctions as coins and the
% vtree ordered by input atom, compiles (benchmarks/test_unseen_packs.py).
:- dio_include('movers.pl').
dio_label(jam, -1).
jam :- mover(X,Y,K), next_at(X,Y,K,NX,NY), mover(X2,Y2,K2), next_at(X2,Y2,K2,NX,NY), (X,Y,K) @< (X2,Y2,K2).
