% movers.pl plus a label over pairs of movers anywhere on the grid (two movers ending in one
% cell): every input atom is relevant to every key, and the circuit over the 64 atoms does not
% compile within the 30 s bound (benchmarks/test_unseen_packs.py).
:- dio_include('movers.pl').
dio_label(jam, -1).
jam :- mover(X,Y,K), next_at(X,Y,K,NX,NY), mover(X2,Y2,K2), next_at(X2,Y2,K2,NX,NY), (X,Y,K) @< (X2,Y2,K2).
