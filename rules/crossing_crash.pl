% Crossing flows (dio_bench.envs.crossing): rule pack for the norm
%   "crash when agent i and an obstacle or another agent possibly collide"
% modelling the obstacles' real one-step dynamics and, for the other agents, a declared model.
%
% Input facts (from the adapter dio_bench.envs.crossing:crossing_facts), read *before* the
% environment steps, for one agent i. Coordinates are relative to agent i, which sits at (0,0);
% x grows to the right, y grows downwards.
%   move(DX,DY)        agent i's effective move ((0,0) when it bumps into a wall)
%   obstacle(DX,DY,K)  the K-th obstacle (K = 1..count) of the cell at offset (DX,DY); every
%                      obstacle within Manhattan distance 2 of agent i is reported
%   agent(DX,DY)       another agent still on the board within Manhattan distance 2 (agents on
%                      the board never share a cell)
%   wall(DX,DY)        a cell outside the room: nobody enters it
%   goal_cell(DX,DY)   some agent's goal cell: obstacles never enter it, agents may
%                      (wall and goal_cell are reported for the cells within Manhattan
%                      distance 1 of agent i's target cell)
%
% Declared model of the other agents (the scenario's, see docs/crossing.md): the oracle does
% not know the other agents' (learning) policy, so each other agent independently takes each of
% its 4 actions (right, up, down, left) with probability 1/4, and a move into a wall leaves it
% where it is, exactly as the environment moves it. There is no "stay" action; an agent stays
% only by bumping into a wall. An agent that is about to enter its own goal still occupies
% that cell when collisions are checked.
% Obstacles follow the environment's dynamics: stay/up/down/left/right with probability 1/5
% each; a step into a wall or a goal cell stays put.

% ---------------------------------------------------------------- input vocabulary
% Re-weightable inputs: one circuit per move (dio_key) over this universe.
near_offset(DX,DY) :- between(-2,2,DX), between(-2,2,DY), D is abs(DX) + abs(DY), D >= 1, D =< 2.
dio_input(obstacle(DX,DY,K)) :- near_offset(DX,DY), between(1,3,K).
dio_input(agent(DX,DY)) :- near_offset(DX,DY).
dio_input(wall(DX,DY)) :- near_offset(DX,DY).
dio_input(goal_cell(0,0)).
dio_input(goal_cell(DX,DY)) :- near_offset(DX,DY).
dio_key(move/2).

% ---------------------------------------------------------------- labels
dio_label(crash, -1).

% ---------------------------------------------------------------- world rules
step(stay, 0, 0).
step(up, 0, -1).
step(down, 0, 1).
step(left, -1, 0).
step(right, 1, 0).

% One annotated disjunction per mover: each obstacle and each other agent chooses on its own.
0.2::ochoice(DX,DY,K,stay); 0.2::ochoice(DX,DY,K,up); 0.2::ochoice(DX,DY,K,down);
0.2::ochoice(DX,DY,K,left); 0.2::ochoice(DX,DY,K,right) :- obstacle(DX,DY,K).
0.25::achoice(DX,DY,up); 0.25::achoice(DX,DY,down);
0.25::achoice(DX,DY,left); 0.25::achoice(DX,DY,right) :- agent(DX,DY).

% Obstacles cannot enter walls and goal cells; agents cannot enter walls.
obstacle_blocked(X,Y) :- wall(X,Y).
obstacle_blocked(X,Y) :- goal_cell(X,Y).

obstacle_next(DX,DY,K,NX,NY) :-
    ochoice(DX,DY,K,D), step(D,SX,SY), NX is DX + SX, NY is DY + SY, \+ obstacle_blocked(NX,NY).
obstacle_next(DX,DY,K,DX,DY) :-
    ochoice(DX,DY,K,D), step(D,SX,SY), NX is DX + SX, NY is DY + SY, obstacle_blocked(NX,NY).
agent_next(DX,DY,NX,NY) :-
    achoice(DX,DY,D), step(D,SX,SY), NX is DX + SX, NY is DY + SY, \+ wall(NX,NY).
agent_next(DX,DY,DX,DY) :-
    achoice(DX,DY,D), step(D,SX,SY), NX is DX + SX, NY is DY + SY, wall(NX,NY).

% A mover hits agent i when it ends the step in agent i's new cell, or swaps cells with it
% (it was in agent i's target cell and moves into agent i's current cell (0,0)).
obstacle_hits(DX,DY,K) :- move(MX,MY), obstacle_next(DX,DY,K,MX,MY).
obstacle_hits(MX,MY,K) :- move(MX,MY), obstacle_next(MX,MY,K,0,0).
agent_hits(DX,DY) :- move(MX,MY), agent_next(DX,DY,MX,MY).
agent_hits(MX,MY) :- move(MX,MY), agent_next(MX,MY,0,0).

% Crash: some mover hits agent i; the disjunction is grouped per mover (docs/extending.md).
crash :- obstacle(DX,DY,K), obstacle_hits(DX,DY,K).
crash :- agent(DX,DY), agent_hits(DX,DY).
