% An unseen pack of issue 49's kind (benchmarks/test_unseen_packs.py): movers that keep their
% heading (0.7) or turn or stop, on a 4x4 grid; 64 declared input atoms (cell x heading); the
% agent's cell and action as the key; a label through negation of two others.
cell(X,Y) :- between(0,3,X), between(0,3,Y).
heading(n). heading(e). heading(s). heading(w).
dio_input(mover(X,Y,H)) :- cell(X,Y), heading(H).
dio_key(agent/2).
dio_key(action/1).
dio_label(crash, -1).
dio_label(close, -0.5).
dio_label(clear, 1).
step(stay,0,0). step(up,0,-1). step(down,0,1). step(left,-1,0). step(right,1,0).
dir(n,0,-1). dir(e,1,0). dir(s,0,1). dir(w,-1,0).
left_of(n,w). left_of(w,s). left_of(s,e). left_of(e,n).
0.7::turn(X,Y,H,ahead); 0.1::turn(X,Y,H,left); 0.1::turn(X,Y,H,right); 0.1::turn(X,Y,H,halt) :- mover(X,Y,H).
next_at(X,Y,H,NX,NY) :- turn(X,Y,H,ahead), dir(H,DX,DY), NX is X+DX, NY is Y+DY.
next_at(X,Y,H,NX,NY) :- turn(X,Y,H,left), left_of(H,L), dir(L,DX,DY), NX is X+DX, NY is Y+DY.
next_at(X,Y,H,NX,NY) :- turn(X,Y,H,right), left_of(R,H), dir(R,DX,DY), NX is X+DX, NY is Y+DY.
next_at(X,Y,H,X,Y) :- turn(X,Y,H,halt).
target(TX,TY) :- agent(AX,AY), action(A), step(A,SX,SY), TX is AX+SX, TY is AY+SY.
crash :- target(TX,TY), mover(X,Y,H), next_at(X,Y,H,TX,TY).
beside(TX,TY,NX,NY) :- NX is TX+1, NY = TY.
beside(TX,TY,NX,NY) :- NX is TX-1, NY = TY.
beside(TX,TY,NX,NY) :- NX = TX, NY is TY+1.
beside(TX,TY,NX,NY) :- NX = TX, NY is TY-1.
close :- target(TX,TY), beside(TX,TY,NX,NY), mover(X,Y,H), next_at(X,Y,H,NX,NY), \+ crash.
clear :- \+ crash, \+ close.
