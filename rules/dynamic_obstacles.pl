% Dynamic obstacles in a gridworld: rule pack for the norm
%   "crash when the agent and an obstacle possibly overlap"
% modelling the environment's real one-step dynamics (dio_bench.envs.gridworld).
%
% Input facts (from the adapter dio_bench.envs.gridworld:gridworld_facts), read *before* the
% environment steps. Coordinates are relative to the agent, which sits at (0,0); x grows to the
% right, y grows downwards (minigrid's convention).
%   move(DX,DY)        the agent's effective move after walls ((0,0) when it bumps a wall)
%   obstacle(DX,DY,K)  the K-th obstacle (K = 1..count) in the cell at offset (DX,DY); every
%                      obstacle within Manhattan distance 2 of the agent is reported
%   blocked(DX,DY)     a cell obstacles cannot enter (wall or goal), reported for the cells
%                      within Manhattan distance 1 of the agent's target cell
%   goal_dir(SX,SY)    signs of the goal's offset (used by the progress pack only)

% ---------------------------------------------------------------- input vocabulary
% Re-weightable inputs (dio_input/1): the compiled engine builds one circuit over this universe
% per value of the context inputs (dio_key/1), an absent atom having weight 0. Obstacles and
% blocked cells: offsets at Manhattan distance 1..2 (the agent's own cell never holds an
% obstacle nor a wall); up to 3 obstacles per cell (a 4th falls back to exact compilation).
% Context inputs: the agent's effective move (5 values) and the goal's direction, so there are
% only a handful of circuits. (Putting move/2 into the universe as well makes one circuit of
% ~18,000 nodes instead of five of ~1,000: slower to evaluate.)
near_offset(DX,DY) :- between(-2,2,DX), between(-2,2,DY), D is abs(DX) + abs(DY), D >= 1, D =< 2.
dio_input(obstacle(DX,DY,K)) :- near_offset(DX,DY), between(1,3,K).
dio_input(blocked(DX,DY)) :- near_offset(DX,DY).
dio_key(move/2).
dio_key(goal_dir/2).

% ---------------------------------------------------------------- labels
dio_label(crash, -1).

% ---------------------------------------------------------------- world rules
% The five unit steps an obstacle may take (stay, up, down, left, right).
step(stay, 0, 0).
step(up, 0, -1).
step(down, 0, 1).
step(left, -1, 0).
step(right, 1, 0).

% Each obstacle (each ground obstacle(DX,DY,K)) chooses its move on its own: one annotated
% disjunction per obstacle, so two threats give 1 - 0.8^2 = 0.36, not 0.40.
0.2::choice(DX,DY,K,stay); 0.2::choice(DX,DY,K,up); 0.2::choice(DX,DY,K,down);
0.2::choice(DX,DY,K,left); 0.2::choice(DX,DY,K,right) :- obstacle(DX,DY,K).

% Where obstacle K of cell (DX,DY) ends up: the chosen neighbour, unless that cell is blocked
% (wall or goal), in which case it stays. Other obstacles and the agent never block it.
next_pos(DX,DY,K,NX,NY) :-
    choice(DX,DY,K,Dir), step(Dir,SX,SY), NX is DX + SX, NY is DY + SY, \+ blocked(NX,NY).
next_pos(DX,DY,K,DX,DY) :-
    choice(DX,DY,K,Dir), step(Dir,SX,SY), NX is DX + SX, NY is DY + SY, blocked(NX,NY).

% An obstacle hits the agent when it ends the step in the agent's new cell (case 1), or when it
% swaps cells with the agent (case 2: it was in the agent's target cell and moves into the
% agent's current cell, (0,0)).
hits(DX,DY,K) :- move(MX,MY), next_pos(DX,DY,K,MX,MY).
hits(MX,MY,K) :- move(MX,MY), next_pos(MX,MY,K,0,0).
% Crash: some obstacle hits the agent. (Grouping the disjunction by obstacle, rather than by
% case, keeps each obstacle's variables together: the SDD over the whole input universe then
% compiles in well under a second instead of minutes.)
crash :- obstacle(DX,DY,K), hits(DX,DY,K).
