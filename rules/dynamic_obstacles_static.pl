% PLACEBO rule pack for the gridworld: deliberately wrong world knowledge.
%
% It believes that obstacles never move. So it predicts a crash (with certainty) exactly when
% the agent's effective move enters a cell that holds an obstacle now, and never otherwise: it
% misses every obstacle that steps into the agent's path, and every "crash" it predicts for an
% obstacle that then walks away is a false alarm. It has the same label and the same inputs as
% rules/dynamic_obstacles.pl, so the `placebo` arm shapes with the same scale, but from rules
% that do not describe the world (`dio-bench check` shows it miscalibrated).

dio_input(obstacle(DX,DY,K)) :- between(-2,2,DX), between(-2,2,DY), D is abs(DX) + abs(DY),
    D >= 1, D =< 2, between(1,3,K).
dio_key(move/2).

dio_label(crash, -1).

crash :- move(MX,MY), obstacle(MX,MY,_).
