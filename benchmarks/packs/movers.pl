% An unseen pack of the kind issue 49 names (benchmarks/test_unseen_packs.py): several
% independently moving obstacles on a 4x4 grid in absolute coordinates, 64 declared input atoms,
% the agent's cell and action as the key, one label defined through negation.
cell(X,Y) :- between(0,3,X), between(0,3,Y).
dio_input(mover(X,Y,K)) :- cell(X,Y), between(1,4,K).
dio_key(agent/2).
dio_key(action/1).
dio_label(crash, -1).
dio_label(safe, 1).
step(stay,0,0).
step(up,0,-1).
step(down,0,1).
step(left,-1,0).
step(right,1,0).
0.2::go(X,Y,K,stay); 0.2::go(X,Y,K,up); 0.2::go(X,Y,K,down); 0.2::go(X,Y,K,left); 0.2::go(X,Y,K,right) :- mover(X,Y,K).
next_at(X,Y,K,NX,NY) :- go(X,Y,K,D), step(D,SX,SY), NX is X+SX, NY is Y+SY.
target(TX,TY) :- agent(AX,AY), action(A), step(A,SX,SY), TX is AX+SX, TY is AY+SY.
crash :- target(TX,TY), mover(X,Y,K), next_at(X,Y,K,TX,TY).
safe :- \+ crash.
