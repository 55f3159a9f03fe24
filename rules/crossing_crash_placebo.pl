% PLACEBO rule pack for the crossing flows: deliberately wrong world knowledge.
%
% It believes that nothing moves, neither the obstacles nor the other agents. So it predicts a
% crash (with certainty) exactly when agent i's effective move enters a cell that holds an
% obstacle or another agent now, and never otherwise: it misses every mover that steps into
% agent i's path and every swap, and each crash it predicts for a mover that then walks away is
% a false alarm. Same label and same inputs as rules/crossing_crash.pl (so the `placebo` arm
% shapes on the same scale), from rules that do not describe the world.

near_offset(DX,DY) :- between(-2,2,DX), between(-2,2,DY), D is abs(DX) + abs(DY), D >= 1, D =< 2.
dio_input(obstacle(DX,DY,K)) :- near_offset(DX,DY), between(1,3,K).
dio_input(agent(DX,DY)) :- near_offset(DX,DY).
dio_input(wall(DX,DY)) :- near_offset(DX,DY).
dio_input(goal_cell(0,0)).
dio_input(goal_cell(DX,DY)) :- near_offset(DX,DY).
dio_key(move/2).

dio_label(crash, -1).

crash :- move(MX,MY), obstacle(MX,MY,_).
crash :- move(MX,MY), agent(MX,MY).
