% The rules of benchmarks/packs/movers*.pl: movers that stay or step (an annotated
% disjunction each), the agent's target cell, a crash, and safe through negation. The packs
% that include this file declare the universe (how many movers a cell) and the keys.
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
