// What the page gets from outside the modules: plotly.js, loaded by index.html from /vendor/plotly.min.js
// (the installed plotly package). Only the two calls the console makes, with loose figure types: the figures
// are built here, plotly's own typings are not vendored.

type PlotlyFigurePart = Record<string, unknown>;

declare const Plotly: {
  newPlot(div: HTMLElement | string, data: PlotlyFigurePart[], layout: PlotlyFigurePart,
          config: PlotlyFigurePart): Promise<unknown>;
  react(div: HTMLElement | string, data: PlotlyFigurePart[], layout: PlotlyFigurePart,
        config: PlotlyFigurePart): Promise<unknown>;
};
